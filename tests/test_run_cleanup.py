"""A run that cannot start leaves nothing behind: no child process, no shared memory, no
half-written run folder, and one line saying why."""

import os
from pathlib import Path

from helpers import hil_config, run_cli


def _shared_memory() -> set[str]:
    return {p.name for p in Path("/dev/shm").iterdir()} if Path("/dev/shm").is_dir() else set()


def _processes_writing_to(folder: Path) -> list[str]:
    found = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit() and int(proc.name) != os.getpid():
            try:
                cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if str(folder) in cmdline:
                found.append(cmdline)
    return found


def _run_that_fails_to_start(tmp_path: Path, config: Path, out: Path):
    before = _shared_memory()
    result = run_cli("abs-hil", "run", "--config", str(config), "--out", str(out), "--quiet")
    assert result.returncode == 4, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert _shared_memory() <= before, "shared-memory rings left behind"
    assert not _processes_writing_to(out), "a logger or emulator is still running"
    return lines[0]


def test_a_logger_that_cannot_start_leaves_no_bus_child_rings_or_files(tmp_path):
    out = tmp_path / "run"
    (out / "trace.csv.part").mkdir(parents=True)  # the logger cannot open its trace file
    line = _run_that_fails_to_start(tmp_path, hil_config(tmp_path), out)
    assert "telemetry logger did not start" in line and str(out) in line
    assert sorted(p.name for p in out.iterdir()) == ["trace.csv.part"]  # only what the test made


def test_a_realtime_setup_that_fails_after_the_emulator_started_stops_it_and_cleans_up(tmp_path):
    config = hil_config(tmp_path, **{"  cpu: null": "  cpu: 1000", "  require: false": "  require: true"})
    out = tmp_path / "run"
    line = _run_that_fails_to_start(tmp_path, config, out)
    assert "CPU affinity" in line
    assert not out.exists()
