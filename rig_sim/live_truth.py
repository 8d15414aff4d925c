"""The emulator's truth, live, in the controller's Rerun recording.

Rerun merges what several processes log under one recording id, so the controller
passes its id (`rig-sim --rerun-recording-id`) and the truth joins its estimate on the
dashboard while the run goes on. Truth rows go out in batches of LIVE_BATCH_TICKS, and
a batch goes out one entity per firmware tick: one `send_columns` takes about 0.1 ms
here, so a whole batch at once would hold up the next reply. truth.rrd gets every tick,
a live viewer one in recording.LIVE_EVERY, as the controller's own live stream.

Two timelines: `firmware_time`, the tick's own time, and `time`, the controller's
(cycle k at k * 1 ms). A tick tagged with command c is the rig's state at the controller's
cycle c + 1 (as abs_hil.summary.truth_at_cycles aligns them), so the first tagged tick
fixes the offset between the clocks; the ticks before it wait for it.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from firmware_protocol.contract import PERIOD_S
from firmware_protocol.recording import BATCH_S, Streams

from .truth import TruthRow, TruthTrace

LOG = logging.getLogger(__name__)
LIVE_BATCH_TICKS = round(BATCH_S / PERIOD_S)  # as often as the controller's dashboard
_COLUMN = {name: i for i, name in enumerate(TruthRow._fields)}


class LiveTruth:
    def __init__(self, recording_id: str, path: Path, url: str | None, wheel_radius_m: float):
        import rerun as rr  # only for a run that records

        self.rr = rr
        self.streams = Streams(rr, recording_id, path, url or None)
        # entity -> (truth column, scale); the names the SIL's rows use for the same truths
        self.series = {"slip/true": ("slip", 1.0), "speed/road_true_kmh": ("road_speed_mps", 3.6),
                       "speed/wheel_true_kmh": ("wheel_omega_radps", 3.6 * wheel_radius_m),
                       "control/brake_torque_nm": ("brake_torque_nm", 1.0), "rig/brake_duty": ("brake_duty", 1.0),
                       "rig/drive_duty": ("drive_duty", 1.0), "rig/state": ("state", 1.0)}
        self.sent = 0                     # truth rows already batched
        self.offset_s: float | None = None
        self.pending: list[tuple] = []  # (stream, entity, indexes, values), one send each

    def on_tick(self, truth: TruthTrace) -> None:
        if self.pending:
            self._send(*self.pending.pop())
        elif len(truth) - self.sent >= LIVE_BATCH_TICKS:
            self._batch(truth, final=False)

    def close(self, truth: TruthTrace) -> None:
        self._batch(truth, final=True)
        while self.pending:
            self._send(*self.pending.pop())
        self.streams.close(LOG, "rig-sim")

    def _batch(self, truth: TruthTrace, final: bool) -> None:
        rows = truth.rows(self.sent, len(truth))
        if self.offset_s is None:
            tagged = np.flatnonzero(rows[:, _COLUMN["cycle"]] >= 0)
            if len(tagged):
                first = rows[tagged[0]]
                self.offset_s = first[_COLUMN["t_s"]] - (first[_COLUMN["cycle"]] + 1) * PERIOD_S
            elif not final:
                return  # no command yet: the controller's time of these ticks is unknown
        if not len(rows):
            return
        first = self.sent
        self.sent += len(rows)
        rr = self.rr
        for rec, step in self.streams:
            part = rows[Streams.kept(step, first)]
            t = part[:, _COLUMN["t_s"]].copy()
            indexes = [rr.TimeColumn("firmware_time", duration=t)]
            if self.offset_s is not None:
                indexes.append(rr.TimeColumn("time", duration=t - self.offset_s))
            self.pending += [(rec, entity, indexes, part[:, _COLUMN[column]] * scale)
                             for entity, (column, scale) in self.series.items()]

    def _send(self, rec, entity: str, indexes: list, values: np.ndarray) -> None:
        if len(values):
            self.rr.send_columns(entity, indexes=indexes, columns=self.rr.Scalars.columns(scalars=values),
                                 recording=rec)
