"""`make bench-export`: what `abs-hil export` (and `abs-hil report`) costs on the default run's folder, the whole
command as a user types it, warm (the second of two runs of each), wall time and the
process's peak resident memory."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from abs_hil.export.formats import FORMATS
from abs_hil.provenance import code_commit, machine_line

BIN = Path(sys.executable).parent


def _timed(cmd: list[str]) -> tuple[float, float]:
    """Wall seconds and the child's peak RSS in MB, from its own rusage (os.wait4)."""
    start = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.monotonic() - start
    if os.waitstatus_to_exitcode(status) != 0:
        err = proc.stderr.read().decode().strip() if proc.stderr is not None else ""
        raise SystemExit(f"export-bench: {' '.join(cmd)} failed: {err}")
    return wall, usage.ru_maxrss / 1024


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m abs_hil.export.bench", description=__doc__)
    parser.add_argument("run_dir", nargs="?", help="a run folder (default: make one with abs-hil run)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="export-bench-") as tmp:
        run_dir = Path(args.run_dir) if args.run_dir else Path(tmp) / "run"
        if not args.run_dir:
            subprocess.run([str(BIN / "abs-hil"), "run", "--rerun", "off", "--quiet", "--out", str(run_dir)],
                           check=True, stdout=subprocess.DEVNULL)
        print(f"{machine_line()}, commit {code_commit()}, {time.strftime('%Y-%m-%d')}")
        print(f"run folder {run_dir}: trace.csv {(run_dir / 'trace.csv').stat().st_size / 1e6:.1f} MB, "
              f"can.log {(run_dir / 'can.log').stat().st_size / 1e6:.1f} MB")
        for fmt in FORMATS:
            out = Path(tmp) / f"out.{fmt}"
            cmd = [str(BIN / "abs-hil"), "export", str(run_dir), "--to", fmt, "--out", str(out), "--force"]
            _timed(cmd)  # cold: the page cache and .pyc files
            wall, rss_mb = _timed(cmd)
            print(f"  --to {fmt:8s} {wall:5.2f} s  peak RSS {rss_mb:6.0f} MB  (warm, the second of two)")
        cmd = [str(BIN / "abs-hil"), "report", str(run_dir), "--out", str(Path(tmp) / "report.html")]
        _timed(cmd)
        wall, rss_mb = _timed(cmd)
        print(f"  report        {wall:5.2f} s  peak RSS {rss_mb:6.0f} MB  (warm, the second of two)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
