"""Telemetry off the hot path, the loop's side: it writes rows into shared-memory rings
(abs_hil/records/frame_rows.py), and a logger process (abs_hil/runtime/logger.py) turns them into files
(trace.csv, can.log), the live status line and the dashboard.

The loop never blocks on it: a full ring overwrites its oldest rows, and the loss is
counted and reported. `in_process`: the logger's drain runs in a thread of this process
instead, for a lockstep run in one process (the in-process experiment, a campaign's
runs), which has no deadline to keep and would otherwise pay a Python start-up and
the imports, about 0.3 s of CPU, per run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from abs_hil.records.frame_rows import FRAME_COLUMNS, FRAMES_PER_TRACE_ROW, frame_row
from abs_hil.records.rows import HilRow
from abs_hil.records.run_folder import read_telemetry
from abs_hil.runtime.logger import DRAIN_EVERY_S, Drain
from abs_hil.runtime.rerun_options import RERUN_OFF, RerunOptions
from firmware_protocol.rings import DONE, Ring, reader_ready

START_TIMEOUT_S = 15.0


class TelemetryUnavailable(RuntimeError):
    """The logger process did not start; the message says where it writes."""


def _rings(rows: int) -> tuple[Ring, Ring]:
    """The trace and frames rings, or TelemetryUnavailable with none left behind."""
    trace = None
    try:
        trace = Ring(rows, len(HilRow._fields))
        return trace, Ring(FRAMES_PER_TRACE_ROW * rows, len(FRAME_COLUMNS))
    except OSError as exc:
        if trace is not None:
            trace.close()
            trace.unlink()
        reason = (f"Python's resource tracker did not start (cannot run {sys.executable}?)"
                  if isinstance(exc, BrokenPipeError) else exc.strerror or str(exc))
        raise TelemetryUnavailable(f"the telemetry rings cannot be made in shared memory (/dev/shm): "
                                   f"{reason}") from None


class Telemetry:
    """The producer side, used by the loop."""

    def __init__(self, run_dir: Path, status_line: bool, can_channel: str, rows: int = 16384,
                 rerun: RerunOptions | None = None, in_process: bool = False):
        self.run_dir = run_dir
        self.trace, self.frames = _rings(rows)
        self._stats: dict | None = None
        self.process: subprocess.Popen[str] | None = None
        self._thread: threading.Thread | None = None
        if in_process:
            self._start_thread(status_line, can_channel, rerun or RERUN_OFF)
            return
        # A process of its own (not multiprocessing): it must not depend on how the
        # parent was started, and it outlives a parent killed mid-run to flush the files.
        # Its own session too (as rig-sim's): a Ctrl-C at the terminal while it is still
        # importing must not kill it; the loop's process says when the files are complete.
        spec = {"run_dir": str(run_dir), "trace_name": self.trace.shm.name, "frames_name": self.frames.shm.name,
                "rows": rows, "status_line": status_line, "can_channel": can_channel,
                "wall_minus_mono": time.time() - time.monotonic(), "parent_pid": os.getpid(),
                "rerun": (rerun or RERUN_OFF).as_json()}
        try:
            self.process = subprocess.Popen([sys.executable, "-m", "abs_hil.runtime.logger", json.dumps(spec)],
                                            stdout=subprocess.PIPE, text=True, preexec_fn=os.setsid)
        except OSError as exc:
            self._release_rings()
            raise TelemetryUnavailable(f"the telemetry logger did not start: cannot run {sys.executable}: "
                                       f"{exc.strerror or exc}") from None
        # Its start-up (imports) takes a core for a moment: let it finish before the loop runs.
        proc, out = self.process, self.process.stdout
        assert out is not None  # stdout=PIPE
        if not reader_ready(self.trace, proc, START_TIMEOUT_S):
            self.close(timeout_s=1.0)
            reason = out.read().strip() or f"exit code {proc.returncode}"
            out.close()
            raise TelemetryUnavailable(f"the telemetry logger did not start: {reason}")
        out.close()

    def _start_thread(self, status_line: bool, can_channel: str, rerun: RerunOptions) -> None:
        try:
            drain = Drain(self.run_dir, self.trace, self.frames, status_line, can_channel,
                          time.time() - time.monotonic(), rerun, in_process=True)
        except OSError as exc:
            self._release_rings()
            raise TelemetryUnavailable(f"the telemetry logger did not start: cannot write {exc.filename}: "
                                       f"{exc.strerror}") from None
        self._finished = threading.Event()

        def run() -> None:
            while not self._finished.wait(DRAIN_EVERY_S):
                drain.step()
            drain.step()
            drain.finish()

        self._thread = threading.Thread(target=run, name="telemetry", daemon=True)
        self._thread.start()

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def row(self, values: Sequence[float]) -> None:
        self.trace.push(values)

    def frame(self, t_mono: float, frame_id: int, data: bytes, is_rx: bool, t_kernel: float = 0.0) -> None:
        self.frames.push(frame_row(t_mono, frame_id, data, is_rx, t_kernel))

    def close(self, timeout_s: float = 10.0) -> dict:
        """Tell the logger to drain and finish; return its counts (rows written, rows lost).
        Closing again returns the same counts."""
        if self._stats is not None:
            return self._stats
        self.trace.header[DONE] = 1.0
        if self._thread is not None:
            self._finished.set()
            self._thread.join()
        else:
            self._stop_process(timeout_s)
        self._release_rings()
        self._stats = read_telemetry(self.run_dir)
        return self._stats

    def _stop_process(self, timeout_s: float) -> None:
        proc = self.process
        if proc is None:
            return
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                proc.wait(2.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def _release_rings(self) -> None:
        for ring in (self.trace, self.frames):
            ring.close()
            ring.unlink()
