"""The telemetry logger process: drains the loop's rings into sinks, off the hot path.

`Telemetry` (abs_hil/runtime/telemetry.py) starts it as `python -m abs_hil.runtime.logger SPEC`. Every
DRAIN_EVERY_S it copies the rows written since the last drain, one block per ring, and
hands each block to that ring's sinks: `write(block)`, and `close()` once at the end.
Data flows one way, from the loop to the files and the dashboard.
"""

from __future__ import annotations

import csv
import json
import logging
import os
import resource
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from abs_hil.analysis.cpu import cpu_shares
from abs_hil.records.frame_rows import EXTENDED_ID_FLAG, FRAME_COLUMNS, FRAMES_PER_TRACE_ROW
from abs_hil.records.rows import ENUMS, HilRow, status_text
from abs_hil.runtime.rerun_options import RerunOptions
from firmware_protocol.diagnostics import show_project_logs
from firmware_protocol.files import AtomicFile, write_text_atomic
from firmware_protocol.recording import BATCH_S
from firmware_protocol.rings import DONE, READY, Ring, RingReader
from firmware_protocol.run_files import CAN_LOG, TELEMETRY_JSON, TRACE_CSV

if TYPE_CHECKING:  # the Rerun SDK loads only when a dashboard is asked for
    from abs_hil.runtime.dashboard import Dashboard

LOG = logging.getLogger(__name__)
DRAIN_EVERY_S = 0.05
_FIELDS = HilRow._fields
_ENUM_INDEX = {_FIELDS.index(name): names for name, names in ENUMS.items()}
_PHASE, _K, _T = _FIELDS.index("phase"), _FIELDS.index("k"), _FIELDS.index("t_s")


def _named(value: float, names: dict[int, str]) -> str:
    name = names.get(int(value))
    return str(value) if name is None else name


class TraceSink(Protocol):
    """Where the trace's rows go: each sink is given every block drained, then closed."""

    def write(self, block: np.ndarray) -> None: ...

    def close(self) -> None: ...


class TraceCsv:
    """trace.csv, written as trace.csv.part and renamed when complete."""

    def __init__(self, out: Path):
        self.fh = AtomicFile(out / TRACE_CSV, newline="")
        csv.writer(self.fh).writerow(_FIELDS)
        # One format per row, applied in C: "%.9g" writes a whole number as one (the
        # trace's counts and flags), and enum fields get their names.
        self.row_format = ",".join("%s" if i in _ENUM_INDEX else "%.9g" for i in range(len(_FIELDS))) + "\n"

    def write(self, block: np.ndarray) -> None:
        rows = block.tolist()
        for i, names in _ENUM_INDEX.items():
            for row in rows:
                row[i] = _named(row[i], names)
        row_format = self.row_format
        self.fh.write("".join([row_format % tuple(row) for row in rows]))

    def close(self) -> None:
        self.fh.close()


class PhaseLines:
    """One stderr line per phase change (`phase ABS at cycle 4540`), for people and scripts."""

    def __init__(self, tty: bool):
        self.cr = "\r" if tty else ""
        self.phase = None

    def write(self, block: np.ndarray) -> None:
        for phase, k in block[:, (_PHASE, _K)].tolist():
            if phase != self.phase:
                self.phase = phase
                print(f"{self.cr}phase {_named(phase, ENUMS['phase'])} at cycle {int(k)}", file=sys.stderr, flush=True)

    def close(self) -> None:
        pass


class StatusLine:
    """The live status line: redrawn in place on a terminal, one line a second otherwise."""

    def __init__(self, tty: bool):
        self.tty = tty
        self.every_s = 0.2 if tty else 1.0
        self.last = 0.0

    def write(self, block: np.ndarray) -> None:
        now = time.monotonic()
        if len(block) and now - self.last >= self.every_s:
            self.last = now
            line = status_text(HilRow._make(block[-1]))
            print(("\r" + line + "   ") if self.tty else line, end="" if self.tty else "\n", file=sys.stderr,
                  flush=True)

    def close(self) -> None:
        if self.tty and self.last:
            print(file=sys.stderr)


class CpuSamples:
    """The logger's own CPU time at each drain (`clock`: its process's, or in-process its
    thread's), against the loop's time and phase."""

    def __init__(self, clock: Callable[[], float] = time.process_time) -> None:
        self.clock = clock
        self.samples: list[tuple[float, float, float]] = []

    def write(self, block: np.ndarray) -> None:
        if len(block):
            self.samples.append((float(block[-1, _T]), float(block[-1, _PHASE]), self.clock()))

    def close(self) -> None:
        pass

    def shares(self) -> dict:
        samples = np.array(self.samples).reshape(-1, 3)
        return cpu_shares(samples[:, 0], [_named(v, ENUMS["phase"]) for v in samples[:, 1]], samples[:, 2])


class DashboardSink:
    """Batches of trace columns to the Rerun dashboard; at the end, the emulator's truth.rrd
    (written alongside, live, by rig-sim) folded into run.rrd."""

    def __init__(self, dash: Dashboard, out: Path) -> None:
        self.dash, self.out = dash, out
        self.pending: list[np.ndarray] = []
        self.last = 0.0

    def write(self, block: np.ndarray) -> None:
        if len(block):
            self.pending.append(block)
        if self.pending and time.monotonic() - self.last >= BATCH_S:
            self._send()

    def _send(self) -> None:
        self.last = time.monotonic()
        block = np.concatenate(self.pending)
        self.pending = []
        cols: dict[str, Any] = {name: block[:, i] for i, name in enumerate(_FIELDS)}
        for i, names in _ENUM_INDEX.items():
            cols[_FIELDS[i]] = [_named(v, names) for v in block[:, i]]
        self.dash.send(cols)

    def close(self) -> None:
        """The emulator has stopped by now (the loop's process stops it first)."""
        if self.pending:
            self._send()
        self.dash.close()
        from abs_hil.runtime.dashboard import merge_truth
        merge_truth(self.out)


class CanLog:
    """can.log in candump format, line for line what python-can's CanutilsLogWriter writes
    (tests/test_logger_sinks.py), from the frames ring; can.CanutilsLogReader reads it.

    A received frame is stamped with the interface's own receive time where it gives one
    (the kernel's, as candump would), a sent one with the loop's clock when it sent it.
    Formatted here rather than through a can.Message per frame: that was two thirds of the
    logger's CPU.
    """

    def __init__(self, out: Path, channel: str, wall_minus_mono: float):
        self.fh = open(out / CAN_LOG, "w")
        self.channel = f"can{channel}" if channel.isdigit() else channel
        self.wall_minus_mono = wall_minus_mono
        self.first_s: float | None = None

    def write(self, block: np.ndarray) -> None:
        lines = []
        for t_mono, t_kernel, fid, is_rx, dlc, *payload in block.tolist():
            t = t_kernel if t_kernel > 0.0 else t_mono + self.wall_minus_mono
            if self.first_s is None:
                self.first_s = t
            fid = int(fid)
            ident = f"{fid & ~EXTENDED_ID_FLAG:08X}" if fid & EXTENDED_ID_FLAG else f"{fid:03X}"
            # No stamp before the first frame's, as CanutilsLogWriter has it.
            lines.append(f"({max(t, self.first_s):f}) {self.channel} {ident}#"
                         f"{bytes(map(int, payload[:int(dlc)])).hex().upper()} {'R' if is_rx else 'T'}\n")
        self.fh.write("".join(lines))

    def close(self) -> None:
        self.fh.close()


def _dashboard(rerun: RerunOptions, out: Path) -> Dashboard | None:
    if rerun.mode == "off":
        return None
    from abs_hil.runtime.dashboard import Dashboard
    try:
        return Dashboard(rerun.mode, out, rerun.url, rerun.thresholds_kmh, rerun.sliding_slope_per_s,
                         rerun.recording_id)
    except Exception as exc:  # the dashboard is never worth losing the run's files
        LOG.warning("dashboard: off (%s)", exc)
        return None


class Drain:
    """Both rings into their sinks: step() hands on what was written since the last step,
    finish() closes the sinks and writes telemetry.json. Raises OSError if the files
    cannot be opened. `in_process`: a thread of the loop's process, not a process of its
    own (its CPU is the thread's; its memory cannot be told from the process's)."""

    def __init__(self, out: Path, trace: Ring, frames: Ring, status_line: bool, can_channel: str,
                 wall_minus_mono: float, rerun: RerunOptions, in_process: bool = False):
        self.out = out
        self.in_process = in_process
        self.trace, self.frames = RingReader(trace), RingReader(frames)
        trace_csv = TraceCsv(out)
        self.can_log = CanLog(out, can_channel, wall_minus_mono)
        self.cpu = CpuSamples(time.thread_time if in_process else time.process_time)
        self.trace_sinks: list[TraceSink] = [trace_csv, self.cpu]
        if status_line:
            tty = sys.stderr.isatty()
            self.trace_sinks += [PhaseLines(tty), StatusLine(tty)]
        dash = _dashboard(rerun, out)
        if dash is not None:
            self.trace_sinks.append(DashboardSink(dash, out))  # last: it rewrites run.rrd when it closes

    def step(self) -> None:
        block = self.trace.drain()
        for sink in self.trace_sinks:
            sink.write(block)
        self.can_log.write(self.frames.drain())

    def finish(self, orphaned: bool = False) -> None:
        for sink in (self.can_log, *self.trace_sinks):
            sink.close()
        trace, frames = self.trace, self.frames
        stats = {"trace_rows": trace.rows_read, "frames": frames.rows_read, "trace_rows_lost": trace.lost,
                 "frames_lost": frames.lost, "orphaned": orphaned, "cpu_share": self.cpu.shares()}
        peak_rss_mb = round(_own_peak_rss_kb() / 1024, 1)
        stats["process_peak_rss_mb" if self.in_process else "peak_rss_mb"] = peak_rss_mb
        write_text_atomic(self.out / TELEMETRY_JSON, json.dumps(stats) + "\n")


def _own_peak_rss_kb() -> int:
    """This address space's peak RSS (VmHWM). Not getrusage's ru_maxrss: it carries over an
    exec, so a logger started by vfork (as subprocess does) would report the loop's peak."""
    try:
        with open("/proc/self/status") as fh:
            return next(int(line.split()[1]) for line in fh if line.startswith("VmHWM:"))
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def main(run_dir: str, trace_name: str, frames_name: str, rows: int, status_line: bool, can_channel: str,
         wall_minus_mono: float, parent_pid: int, rerun: dict[str, Any]) -> None:
    """Drain both rings until the loop says it is done, or its process is gone."""
    # The loop's process decides when the files are complete (it says so, or it is gone):
    # a Ctrl-C at the terminal, which reaches the whole process group, must not cut them short.
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_IGN)
    # Files and dashboard yield to the loop and to the emulator, which share these cores.
    os.nice(10)
    trace = Ring(rows, len(_FIELDS), trace_name)
    frames = Ring(FRAMES_PER_TRACE_ROW * rows, len(FRAME_COLUMNS), frames_name)
    try:
        drain = Drain(Path(run_dir), trace, frames, status_line, can_channel, wall_minus_mono,
                      RerunOptions.from_json(rerun))
    except OSError as exc:
        # On stdout, which the parent reads only when the start fails: its one-line error.
        print(f"cannot write {exc.filename}: {exc.strerror}", flush=True)
        sys.exit(1)
    os.dup2(2, 1)  # started: anything printed from now on goes where the status line goes
    trace.header[READY] = 1.0
    while True:
        finishing = trace.header[DONE] == 1.0
        orphaned = os.getppid() != parent_pid
        drain.step()
        if finishing or orphaned:
            break
        time.sleep(DRAIN_EVERY_S)
    drain.finish(orphaned)
    trace.close()
    frames.close()


if __name__ == "__main__":
    show_project_logs()  # diagnostics on stderr
    main(**json.loads(sys.argv[1]))
