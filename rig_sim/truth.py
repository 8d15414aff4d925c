"""The emulator's truth trace: one row per firmware tick, what the rig really did.

`truth.csv`'s header is `TruthRow`'s fields. Rows are kept in numpy blocks (no per-row
objects for the collector to scan); the enum fields (`state`, `road`) are stored as
numbers and written by name.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import NamedTuple

import numpy as np

from firmware_protocol.files import AtomicFile
from firmware_protocol.frames import FirmwareState

from .friction import ROADS

_ROAD_NAMES = tuple(ROADS)
ROAD_INDEX = {name: i for i, name in enumerate(_ROAD_NAMES)}


class TruthRow(NamedTuple):
    t_s: float
    cycle: int                   # CycleCounter of the command in force (-1: none yet)
    state: FirmwareState
    road: int                    # ROAD_INDEX of the friction curve
    wheel_omega_radps: float
    road_omega_radps: float
    slip: float
    brake_torque_nm: float
    brake_duty: float
    drive_duty: float
    road_speed_mps: float
    road_distance_m: float
    reply_latency_us: float      # command read to reply sent, of the reply since the last row (nan: none)
    cpu_s: float                 # the emulator's user+system CPU time so far (realtime; else nan)


class TruthTrace:
    BLOCK = 60_000

    def __init__(self):
        self._blocks = [np.empty((self.BLOCK, len(TruthRow._fields)))]
        self._n = 0

    def append(self, row: TruthRow) -> None:
        i = self._n % self.BLOCK
        if i == 0 and self._n:
            self._blocks.append(np.empty((self.BLOCK, len(TruthRow._fields))))
        self._blocks[-1][i] = row
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def rows(self, start: int, stop: int) -> np.ndarray:
        """Rows start..stop-1 as one new array."""
        parts = [self._blocks[b][max(start - b * self.BLOCK, 0):stop - b * self.BLOCK]
                 for b in range(start // self.BLOCK, (stop - 1) // self.BLOCK + 1)] if stop > start else []
        return np.concatenate(parts) if parts else np.empty((0, len(TruthRow._fields)))

    def write_csv(self, path: Path) -> None:
        """Through a temporary file, so a crash never leaves a half-written trace."""
        with AtomicFile(path, newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(TruthRow._fields)
            for n in range(self._n):
                r = self._blocks[n // self.BLOCK][n % self.BLOCK]
                writer.writerow([f"{r[0]:.6f}", int(r[1]), FirmwareState(int(r[2])).name, _ROAD_NAMES[int(r[3])],
                                 *(f"{v:.9g}" for v in r[4:])])
