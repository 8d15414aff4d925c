"""The emulator's truth, live, in the controller's Rerun recording, sent by a process of
its own so that no viewer can hold up a reply.

The firmware loop only writes each tick's truth row into a shared-memory ring
(firmware_protocol/rings.py, as the controller's loop does for its logger): about a
microsecond, and it never blocks. `python -m rig_sim.live_truth SPEC`, started by
`LiveTruth` before the firmware loop runs (so at normal priority, and niced), drains the
ring and does all the Rerun work: connecting to a viewer, batching, a full gRPC buffer, the
final flush. A viewer that is there, absent, slow or killed can only slow that process.
(Its send_columns ran in the firmware loop before, and a live viewer once held up the
replies for 41 cycles in a row.)

Rerun merges what several processes log under one recording id, so the controller passes
its id (`rig-sim --rerun-recording-id`) and the truth joins its estimate on the dashboard
while the run goes on. truth.rrd gets every tick, a live viewer one in recording.LIVE_EVERY,
as the controller's own live stream; a batch goes out every recording.BATCH_S.

Two timelines: `firmware_time`, the tick's own time, and `time`, the controller's (cycle k
at k * 1 ms). A tick tagged with command c is the rig's state at the controller's cycle
c + 1 (as abs_hil.analysis.summary.truth_at_cycles aligns them), so the first tagged tick fixes the
offset between the clocks; the ticks before it wait for it.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import firmware_protocol.no_asammdf  # noqa: F401  # before python-can: see that module
from firmware_protocol.contract import PERIOD_S
from firmware_protocol.diagnostics import show_project_logs
from firmware_protocol.files import write_text_atomic
from firmware_protocol.recording import BATCH_S, Streams
from firmware_protocol.rings import DONE, READY, Ring, RingReader, reader_ready
from firmware_protocol.truth import TruthRow

LOG = logging.getLogger(__name__)
RING_ROWS = 32768                 # ticks the ring holds: 33 s of a sender that fell behind
DRAIN_EVERY_S = 0.05
START_TIMEOUT_S = 15.0
FINISH_TIMEOUT_S = 10.0           # the final flush to a live viewer takes at most LIVE_FLUSH_S
_COLUMN = {name: i for i, name in enumerate(TruthRow._fields)}
# entity -> (truth column, scale); the names the SIL's rows use for the same truths
_SERIES = {"slip/true": ("slip", 1.0), "speed/road_true_kmh": ("road_speed_mps", 3.6),
           "speed/wheel_true_kmh": ("wheel_omega_radps", None),
           "control/brake_torque_nm": ("brake_torque_nm", 1.0), "rig/brake_duty": ("brake_duty", 1.0),
           "rig/drive_duty": ("drive_duty", 1.0), "rig/state": ("state", 1.0)}


class LiveTruthUnavailable(RuntimeError):
    """The live-truth process did not start; the message says why."""


class LiveTruth:
    """The firmware loop's side: push() each tick's row, close() at the end."""

    def __init__(self, recording_id: str, path: Path, url: str | None, wheel_radius_m: float):
        self.ring = Ring(RING_ROWS, len(TruthRow._fields))
        self.stats: dict = {}
        self.stats_path = path.with_name(path.stem + ".stats.json")  # the process's counts, read at close
        self.stats_path.unlink(missing_ok=True)
        spec = {"ring_name": self.ring.shm.name, "rows": RING_ROWS, "recording_id": recording_id,
                "path": str(path), "url": url, "wheel_radius_m": wheel_radius_m, "parent_pid": os.getpid(),
                "stats_path": str(self.stats_path)}
        try:
            # Its own session: a Ctrl-C at the terminal must not cut the recording short; the
            # emulator says when it is complete (or is gone).
            self.process = subprocess.Popen([sys.executable, "-m", "rig_sim.live_truth", json.dumps(spec)],
                                            stdout=subprocess.PIPE, text=True, start_new_session=True)
        except OSError as exc:
            self._release()
            raise LiveTruthUnavailable(f"cannot run {sys.executable}: {exc.strerror or exc}") from None
        # Its start-up (the Rerun SDK's import) takes a core for a moment: before the firmware runs.
        proc, out = self.process, self.process.stdout
        assert out is not None  # stdout=PIPE
        if not reader_ready(self.ring, proc, START_TIMEOUT_S):
            proc.kill()
            reason = out.read().strip() or f"exit code {proc.wait()}"
            out.close()
            self._release()
            raise LiveTruthUnavailable(f"the live-truth process did not start: {reason}")
        out.close()
        self.push = self.ring.push  # one row per firmware tick, straight into the segment

    def close(self) -> dict:
        """Say the truth is complete, wait for the process to send and flush it; its counts."""
        self.ring.header[DONE] = 1.0
        try:
            self.process.wait(FINISH_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            LOG.warning("rig-sim: the live-truth process did not finish in %g s; stopped", FINISH_TIMEOUT_S)
            self.process.kill()
            self.process.wait()
        path = self.stats_path
        self.stats = json.loads(path.read_text()) if path.exists() else {
            "error": f"the live-truth process wrote no statistics (exit code {self.process.returncode})"}
        path.unlink(missing_ok=True)
        self._release()
        return self.stats

    def _release(self) -> None:
        self.ring.close()
        self.ring.unlink()


class _Sender:
    """The process's side: rows from the ring to truth.rrd and a live viewer, in batches."""

    def __init__(self, rr: Any, recording_id: str, path: Path, url: str | None, wheel_radius_m: float) -> None:
        self.rr = rr
        self.streams = Streams(rr, recording_id, path, url or None)
        self.series = {entity: (column, 3.6 * wheel_radius_m if scale is None else scale)
                       for entity, (column, scale) in _SERIES.items()}
        self.sent = 0                     # rows already sent
        self.offset_s: float | None = None
        self.pending: list[np.ndarray] = []
        self.last_batch = time.monotonic()

    def take(self, block: np.ndarray, final: bool = False) -> None:
        if len(block):
            self.pending.append(block)
        if final or time.monotonic() - self.last_batch >= BATCH_S:
            self._batch(final)

    def _batch(self, final: bool) -> None:
        self.last_batch = time.monotonic()
        if not self.pending:
            return
        rows = np.concatenate(self.pending)
        if self.offset_s is None:
            tagged = np.flatnonzero(rows[:, _COLUMN["cycle"]] >= 0)
            if len(tagged):
                first = rows[tagged[0]]
                self.offset_s = first[_COLUMN["t_s"]] - (first[_COLUMN["cycle"]] + 1) * PERIOD_S
            elif not final:
                return  # no command yet: the controller's time of these ticks is unknown
        self.pending = []
        rr, first_row = self.rr, self.sent
        self.sent += len(rows)
        for rec, step in self.streams:
            part = rows[Streams.kept(step, first_row)]
            if not len(part):
                continue
            t = part[:, _COLUMN["t_s"]].copy()
            indexes = [rr.TimeColumn("firmware_time", duration=t)]
            if self.offset_s is not None:
                indexes.append(rr.TimeColumn("time", duration=t - self.offset_s))
            for entity, (column, scale) in self.series.items():
                rr.send_columns(entity, indexes=indexes, columns=rr.Scalars.columns(scalars=part[:, _COLUMN[column]]
                                                                                    * scale), recording=rec)

    def close(self) -> None:
        self.streams.close(LOG, "rig-sim live truth")


def main(ring_name: str, rows: int, recording_id: str, path: str, url: str | None, wheel_radius_m: float,
         parent_pid: int, stats_path: str) -> None:
    """Drain the ring into the recording until the emulator says it is done, or is gone."""
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_IGN)
    os.nice(10)  # yields to the firmware and to the controller, which share these cores
    ring = Ring(rows, len(TruthRow._fields), ring_name)
    try:
        import rerun as rr
        sender = _Sender(rr, recording_id, Path(path), url, wheel_radius_m)
    except Exception as exc:  # said on stdout, which the emulator reads when the start fails
        print(f"{type(exc).__name__}: {exc}", flush=True)
        sys.exit(1)
    os.dup2(2, 1)
    reader = RingReader(ring)
    ring.header[READY] = 1.0
    while True:
        done = ring.header[DONE] == 1.0
        orphaned = os.getppid() != parent_pid
        block = reader.drain()
        if done or orphaned:
            sender.take(block, final=True)
            break
        sender.take(block)
        time.sleep(DRAIN_EVERY_S)
    sender.close()
    stats = {"rows": reader.rows_read, "rows_lost": reader.lost, "orphaned": orphaned}
    write_text_atomic(Path(stats_path), json.dumps(stats) + "\n")
    ring.close()


if __name__ == "__main__":
    show_project_logs()  # diagnostics on stderr
    main(**json.loads(sys.argv[1]))
