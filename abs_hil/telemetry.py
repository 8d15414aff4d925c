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

FRAME_COLUMNS = ("t_mono", "frame_id", "is_rx", "dlc", *(f"b{i}" for i in range(8)))
EXTENDED_ID_FLAG = 0x8000_0000  # frame_id | this: a 29-bit identifier (the contract uses 11-bit ones)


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

    def __init__(self, run_dir: Path, trace_columns: tuple[str, ...], enum_columns: dict[str, dict[int, str]],
                 status_line: bool, can_channel: str, rows: int = 16384, rerun: dict | None = None):
        self.run_dir = run_dir
        self.trace = Ring(rows, len(trace_columns))
        self.frames = Ring(4 * rows, len(FRAME_COLUMNS))
        # A process of its own (not multiprocessing): it must not depend on how the
        # parent was started, and it outlives a parent killed mid-run to flush the files.
        spec = {"run_dir": str(run_dir), "trace_name": self.trace.shm.name, "frames_name": self.frames.shm.name,
                "rows": rows, "columns": list(trace_columns),
                "enum_columns": {c: {str(k): v for k, v in names.items()} for c, names in enum_columns.items()},
                "status_line": status_line, "can_channel": can_channel,
                "wall_minus_mono": time.time() - time.monotonic(), "parent_pid": os.getpid(),
                "rerun": rerun or {"mode": "off"}}
        self.process = subprocess.Popen([sys.executable, "-m", "abs_hil.telemetry", json.dumps(spec)])
        # Its start-up (imports) takes a core for a moment: let it finish before the loop runs.
        deadline = time.monotonic() + 15.0
        while self.trace.header[2] != 1.0:
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("the telemetry logger did not start")
            time.sleep(0.01)

    def row(self, values) -> None:
        self.trace.push(values)

    def frame(self, t_mono: float, frame_id: int, data: bytes, is_rx: bool) -> None:
        self.frames.push((t_mono, frame_id, is_rx, len(data), *data, *_PAD[len(data):]))

    def close(self, timeout_s: float = 10.0) -> dict:
        """Tell the logger to drain and finish; return its counts (rows written, rows lost)."""
        self.trace.header[1] = 1.0
        try:
            self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.terminate()
            self.process.wait(2.0)
        for ring in (self.trace, self.frames):
            ring.close()
            ring.shm.unlink()
        stats = self.run_dir / "telemetry.json"
        return json.loads(stats.read_text()) if stats.exists() else {"error": "the logger wrote no statistics"}


_PAD = (0,) * 8
DASHBOARD_BATCH_S = 0.2  # one send_columns per series this often: the viewer lags by at most this


def logger_main(run_dir: str, trace_name: str, frames_name: str, rows: int, columns: list[str],
                enum_columns: dict[str, dict[str, str]], status_line: bool, can_channel: str,
                wall_minus_mono: float, parent_pid: int, rerun: dict) -> None:
    """The logger process: drains both rings every 50 ms until told to stop or orphaned."""
    out = Path(run_dir)
    columns = tuple(columns)
    # The loop's process decides when the files are complete (it says so, or it is gone):
    # a Ctrl-C at the terminal, which reaches the whole process group, must not cut them short.
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_IGN)
    # Files and dashboard yield to the loop and to the emulator, which share these cores.
    os.nice(10)
    enum_columns = {c: {int(k): v for k, v in names.items()} for c, names in enum_columns.items()}
    trace = Ring(rows, len(columns), trace_name)
    frames = Ring(4 * rows, len(FRAME_COLUMNS), frames_name)
    trace_tmp = out / "trace.csv.part"
    fh = open(trace_tmp, "w", newline="")
    writer = csv.writer(fh)
    writer.writerow(columns)
    can_log = can.CanutilsLogWriter(str(out / "can.log"), channel=can_channel)
    enum_index = {columns.index(c): names for c, names in enum_columns.items()}
    done = {"trace": 0, "frames": 0}
    lost = {"trace": 0, "frames": 0}
    last_status = 0.0
    tty = sys.stderr.isatty()
    phase_i, k_i = columns.index("phase"), columns.index("k")
    phase = None
    cr = "\r" if tty else ""

    def drain(ring: Ring, key: str):
        head = int(ring.header[0])
        start = done[key]
        if head - start > ring.rows:
            lost[key] += head - start - ring.rows
            start = head - ring.rows
        chunk = [ring.data[i % ring.rows].copy() for i in range(start, head)]
        done[key] = head
        return chunk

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
    trace.header[2] = 1.0  # ready
    while True:
        finishing = trace.header[1] == 1.0
        orphaned = os.getppid() != parent_pid
        rows_now = drain(trace, "trace")
        for row in rows_now:
            writer.writerow([enum_index[i].get(int(v), str(v)) if i in enum_index else _fmt(v)
                             for i, v in enumerate(row)])
            if status_line and row[phase_i] != phase:  # one line per phase change, for people and scripts
                phase = row[phase_i]
                print(f"{cr}phase {enum_index[phase_i].get(int(phase), '?')} at cycle {int(row[k_i])}",
                      file=sys.stderr, flush=True)
        if dash is not None:
            pending.extend(rows_now)
            if pending and (finishing or orphaned or time.monotonic() - last_dash >= DASHBOARD_BATCH_S):
                last_dash = time.monotonic()
                block = np.array(pending)
                pending = []
                cols = {c: block[:, i] for i, c in enumerate(columns)}
                for i, names in enum_index.items():
                    cols[columns[i]] = [names.get(int(v), str(v)) for v in block[:, i]]
                dash.send(cols)
        for row in drain(frames, "frames"):
            dlc, fid = int(row[3]), int(row[1])
            can_log.on_message_received(can.Message(
                timestamp=row[0] + wall_minus_mono, arbitration_id=fid & ~EXTENDED_ID_FLAG,
                is_extended_id=bool(fid & EXTENDED_ID_FLAG),
                is_rx=bool(row[2]), dlc=dlc, data=bytes(int(b) for b in row[4:4 + dlc])))
        now = time.monotonic()
        if status_line and done["trace"] and now - last_status >= (0.2 if tty else 1.0):
            last_status = now
            latest = trace.data[(done["trace"] - 1) % trace.rows]
            line = _status_text(dict(zip(columns, latest)), enum_columns)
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
    (out / "telemetry.json").write_text(json.dumps({
        "trace_rows": done["trace"], "frames": done["frames"], "trace_rows_lost": lost["trace"],
        "frames_lost": lost["frames"], "orphaned": orphaned}) + "\n")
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


def _fmt(v: float) -> str:
    return repr(int(v)) if v.is_integer() and abs(v) < 2**53 else f"{v:.9g}"


def _status_text(r: dict, enums: dict[str, dict[int, str]]) -> str:
    phase = enums["phase"].get(int(r["phase"]), "?")
    fw = enums["fw_state"].get(int(r["fw_state"]), "?")
    return (f"{phase:10s} fw {fw:10s} road {r['road_speed_mps'] * 3.6:6.1f} km/h  slip {r['slip_est']:+.3f}"
            f"  ref {r['slip_ref']:.3f}  cycle {int(r['k']):7d}  late {int(r['late_cycles'])}"
            f"  missed {int(r['missed_cycles'])}")


if __name__ == "__main__":
    logger_main(**json.loads(sys.argv[1]))
