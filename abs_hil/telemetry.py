"""Telemetry off the hot path: the loop writes rows into shared-memory rings, a logger
process turns them into files (trace.csv, can.log) and the live status line.

Data flows one way, from the loop (producer) to the logger. The loop never blocks on
it: a full ring overwrites its oldest rows, and the loss is counted and reported.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from multiprocessing import resource_tracker, shared_memory
from pathlib import Path

import can
import numpy as np

from .cpu import cpu_shares
from .rows import ENUMS, HilRow, status_text

FRAME_COLUMNS = ("t_mono", "frame_id", "is_rx", "dlc", *(f"b{i}" for i in range(8)))
START_TIMEOUT_S = 15.0
EXTENDED_ID_FLAG = 0x8000_0000  # frame_id | this: a 29-bit identifier (the contract uses 11-bit ones)


class TelemetryUnavailable(RuntimeError):
    """The logger process did not start; the message says where it writes."""


class Ring:
    """Fixed-size ring of float64 rows in shared memory: one writer, one reader."""

    def __init__(self, rows: int, columns: int, name: str | None = None):
        size = 8 * (3 + rows * columns)
        self.shm = shared_memory.SharedMemory(name=name, create=name is None, size=size)
        if name is not None:
            # Attaching registers the segment with this process's resource tracker, which
            # would unlink it when the reader exits (Python < 3.13 has no track=False).
            resource_tracker.unregister(self.shm._name, "shared_memory")
        buf = np.ndarray((3 + rows * columns,), dtype=np.float64, buffer=self.shm.buf)
        self.header = buf[:3]          # [rows written, done flag, logger ready]
        self.data = buf[3:].reshape(rows, columns)
        self.rows = rows
        self._count = 0
        if name is None:
            self.header[:] = 0.0

    def push(self, row) -> None:
        self.data[self._count % self.rows] = row
        self._count += 1
        self.header[0] = self._count   # after the data: x86 keeps stores in order

    def close(self) -> None:
        self.header = self.data = None
        self.shm.close()


class Telemetry:
    """The producer side, used by the loop."""

    def __init__(self, run_dir: Path, status_line: bool, can_channel: str, rows: int = 16384,
                 rerun: dict | None = None):
        self.run_dir = run_dir
        self.trace = Ring(rows, len(HilRow._fields))
        self.frames = Ring(4 * rows, len(FRAME_COLUMNS))
        # A process of its own (not multiprocessing): it must not depend on how the
        # parent was started, and it outlives a parent killed mid-run to flush the files.
        spec = {"run_dir": str(run_dir), "trace_name": self.trace.shm.name, "frames_name": self.frames.shm.name,
                "rows": rows, "status_line": status_line, "can_channel": can_channel,
                "wall_minus_mono": time.time() - time.monotonic(), "parent_pid": os.getpid(),
                "rerun": rerun or {"mode": "off"}}
        self._stats: dict | None = None
        try:
            self.process = subprocess.Popen([sys.executable, "-m", "abs_hil.telemetry", json.dumps(spec)],
                                            stdout=subprocess.PIPE, text=True)
        except OSError:
            self._release_rings()
            raise
        # Its start-up (imports) takes a core for a moment: let it finish before the loop runs.
        deadline = time.monotonic() + START_TIMEOUT_S
        while self.trace.header[2] != 1.0:
            if self.process.poll() is not None or time.monotonic() > deadline:
                self.close(timeout_s=1.0)
                reason = self.process.stdout.read().strip() or f"exit code {self.process.returncode}"
                self.process.stdout.close()
                raise TelemetryUnavailable(f"the telemetry logger did not start: {reason}")
            time.sleep(0.01)
        self.process.stdout.close()

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def row(self, values) -> None:
        self.trace.push(values)

    def frame(self, t_mono: float, frame_id: int, data: bytes, is_rx: bool) -> None:
        self.frames.push((t_mono, frame_id, is_rx, len(data), *data, *_PAD[len(data):]))

    def close(self, timeout_s: float = 10.0) -> dict:
        """Tell the logger to drain and finish; return its counts (rows written, rows lost).
        Closing again returns the same counts."""
        if self._stats is not None:
            return self._stats
        self.trace.header[1] = 1.0
        try:
            self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.terminate()
            try:
                self.process.wait(2.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._release_rings()
        stats = self.run_dir / "telemetry.json"
        self._stats = json.loads(stats.read_text()) if stats.exists() else {"error": "the logger wrote no statistics"}
        return self._stats

    def _release_rings(self) -> None:
        for ring in (self.trace, self.frames):
            ring.close()
            ring.shm.unlink()


_PAD = (0,) * 8
DASHBOARD_BATCH_S = 0.2  # one send_columns per series this often: the viewer lags by at most this


def logger_main(run_dir: str, trace_name: str, frames_name: str, rows: int, status_line: bool, can_channel: str,
                wall_minus_mono: float, parent_pid: int, rerun: dict) -> None:
    """The logger process: drains both rings every 50 ms until told to stop or orphaned."""
    out = Path(run_dir)
    columns = HilRow._fields
    # The loop's process decides when the files are complete (it says so, or it is gone):
    # a Ctrl-C at the terminal, which reaches the whole process group, must not cut them short.
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_IGN)
    # Files and dashboard yield to the loop and to the emulator, which share these cores.
    os.nice(10)
    trace = Ring(rows, len(columns), trace_name)
    frames = Ring(4 * rows, len(FRAME_COLUMNS), frames_name)
    trace_tmp = out / "trace.csv.part"
    try:
        fh = open(trace_tmp, "w", newline="")
        csv.writer(fh).writerow(columns)
        can_log = can.CanutilsLogWriter(str(out / "can.log"), channel=can_channel)
    except OSError as exc:
        # On stdout, which the parent reads only when the start fails: its one-line error.
        print(f"cannot write {exc.filename}: {exc.strerror}", flush=True)
        sys.exit(1)
    enum_index = {columns.index(c): names for c, names in ENUMS.items()}
    done = {"trace": 0, "frames": 0}
    lost = {"trace": 0, "frames": 0}
    last_status = 0.0
    tty = sys.stderr.isatty()
    phase_i, k_i = columns.index("phase"), columns.index("k")
    phase = None
    cr = "\r" if tty else ""

    def drain(ring: Ring, key: str) -> np.ndarray:
        """The rows written since the last drain, as one copied block (oldest first)."""
        head = int(ring.header[0])
        start = done[key]
        if head - start > ring.rows:
            lost[key] += head - start - ring.rows
            start = head - ring.rows
        done[key] = head
        a, b = start % ring.rows, head % ring.rows
        if head - start == 0:
            return ring.data[:0].copy()
        if a < b:
            return ring.data[a:b].copy()
        return np.concatenate((ring.data[a:], ring.data[:b]))

    # One format per row, applied in C: "%.9g" writes a whole number as one (the trace's
    # counts and flags), and enum columns get their names.
    row_format = ",".join("%s" if i in enum_index else "%.9g" for i in range(len(columns))) + "\n"
    cpu_samples: list[tuple[float, float, float]] = []  # (t_s of the last row, phase, CPU s)
    t_i = columns.index("t_s")

    dash = None
    if rerun.get("mode", "off") != "off":
        from .dashboard import Dashboard
        try:
            dash = Dashboard(rerun["mode"], out, rerun.get("url"), rerun.get("thresholds_kmh"),
                             rerun.get("sliding_slope_per_s"),
                             log=lambda text: print(text, file=sys.stderr, flush=True))
        except Exception as exc:  # the dashboard is never worth losing the run's files
            print(f"dashboard: off ({exc})", file=sys.stderr, flush=True)
    pending: list = []
    last_dash = 0.0
    orphaned = False
    os.dup2(2, 1)  # started: anything printed from now on goes where the status line goes
    trace.header[2] = 1.0  # ready
    while True:
        finishing = trace.header[1] == 1.0
        orphaned = os.getppid() != parent_pid
        rows_now = drain(trace, "trace")
        lines = []
        for row in rows_now.tolist():
            if status_line and row[phase_i] != phase:  # one line per phase change, for people and scripts
                phase = row[phase_i]
                print(f"{cr}phase {enum_index[phase_i].get(int(phase), '?')} at cycle {int(row[k_i])}",
                      file=sys.stderr, flush=True)
            for i, names in enum_index.items():
                row[i] = names.get(int(row[i]), str(row[i]))
            lines.append(row_format % tuple(row))
        fh.write("".join(lines))
        if len(rows_now):
            cpu_samples.append((float(rows_now[-1, t_i]), float(rows_now[-1, phase_i]), time.process_time()))
        if dash is not None:
            if len(rows_now):
                pending.append(rows_now)
            if pending and (finishing or orphaned or time.monotonic() - last_dash >= DASHBOARD_BATCH_S):
                last_dash = time.monotonic()
                block = np.concatenate(pending)
                pending = []
                cols = {c: block[:, i] for i, c in enumerate(columns)}
                for i, names in enum_index.items():
                    cols[columns[i]] = [names.get(int(v), str(v)) for v in block[:, i]]
                dash.send(cols)
        for t_mono, fid, is_rx, dlc, *payload in drain(frames, "frames").tolist():
            fid, dlc = int(fid), int(dlc)
            can_log.on_message_received(can.Message(
                timestamp=t_mono + wall_minus_mono, arbitration_id=fid & ~EXTENDED_ID_FLAG,
                is_extended_id=bool(fid & EXTENDED_ID_FLAG),
                is_rx=bool(is_rx), dlc=dlc, data=bytes(int(b) for b in payload[:dlc])))
        now = time.monotonic()
        if status_line and done["trace"] and now - last_status >= (0.2 if tty else 1.0):
            last_status = now
            latest = trace.data[(done["trace"] - 1) % trace.rows]
            line = status_text(HilRow._make(latest))
            print(("\r" + line + "   ") if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)
        if finishing or orphaned:
            break
        time.sleep(0.05)
    if status_line and tty:
        print(file=sys.stderr)
    fh.close()
    os.replace(trace_tmp, out / "trace.csv")
    can_log.stop()
    if dash is not None:
        _send_truth(dash, out)
        dash.close()
    samples = np.array(cpu_samples).reshape(-1, 3)
    phase_names = [enum_index[phase_i].get(int(v), "?") for v in samples[:, 1]]
    (out / "telemetry.json").write_text(json.dumps({
        "trace_rows": done["trace"], "frames": done["frames"], "trace_rows_lost": lost["trace"],
        "frames_lost": lost["frames"], "orphaned": orphaned,
        "cpu_share": cpu_shares(samples[:, 0], phase_names, samples[:, 2])}) + "\n")
    trace.close()
    frames.close()


def _send_truth(dash, out: Path) -> None:
    """The emulator's true slip, known once it has written truth.csv, aligned by cycle."""
    from .summary import truth_at_cycles
    from .trace import read_csv
    truth_path = out / "truth.csv"
    if not truth_path.exists():
        return
    trace = read_csv(out / "trace.csv")
    if len(trace.get("k", [])):
        slip = truth_at_cycles(read_csv(truth_path), trace["k"])
        if slip is not None:
            dash.send({"t_s": trace["t_s"], "slip_true": slip})


if __name__ == "__main__":
    logger_main(**json.loads(sys.argv[1]))
