"""The emulator's truth trace: one row per firmware tick, what the rig really did.

`truth.csv`'s header is `TruthRow`'s fields (firmware_protocol/truth.py, the schema the
controller reads). Rows are kept in numpy blocks (no per-row
objects for the collector to scan); the enum fields (`state`, `road`) are stored as
numbers and written by name.
"""

from __future__ import annotations

import csv
import struct
from pathlib import Path

import numpy as np

from firmware_protocol.files import AtomicFile
from firmware_protocol.frames import FirmwareState
from firmware_protocol.truth import TruthRow

from .friction import ROADS

_ROAD_NAMES = tuple(ROADS)
ROAD_INDEX = {name: i for i, name in enumerate(_ROAD_NAMES)}
_STATE_NAMES = {int(s): s.name for s in FirmwareState}
_WRITE_ROWS = 4096


class TruthTrace:
    BLOCK = 60_000
    # Each row is packed into its block: numpy's row assignment cost twice as much, once a tick.
    _ROW = struct.Struct(f"={len(TruthRow._fields)}d")

    def __init__(self) -> None:
        self._blocks: list[np.ndarray] = []
        self._block_bytes = memoryview(b"")  # the last block's
        self._n = 0

    def append(self, row: TruthRow) -> None:
        i = self._n % self.BLOCK
        if i == 0:
            self._blocks.append(np.empty((self.BLOCK, len(TruthRow._fields))))
            self._block_bytes = memoryview(self._blocks[-1].data).cast("B")
        self._ROW.pack_into(self._block_bytes, i * self._ROW.size, *row)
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
        # One format per row, applied in C (a tenth of the in-process experiment's CPU went
        # into formatting this file value by value); csv.writer's line ends, as before.
        row_format = "%.6f,%d,%s,%s," + ",".join(["%.9g"] * (len(TruthRow._fields) - 4)) + "\r\n"
        with AtomicFile(path, newline="") as fh:
            csv.writer(fh).writerow(TruthRow._fields)
            for start in range(0, self._n, _WRITE_ROWS):  # in chunks: no whole trace as Python floats
                rows = self.rows(start, min(start + _WRITE_ROWS, self._n)).tolist()
                fh.write("".join([row_format % (r[0], r[1], _STATE_NAMES[int(r[2])], _ROAD_NAMES[int(r[3])], *r[4:])
                                  for r in rows]))
