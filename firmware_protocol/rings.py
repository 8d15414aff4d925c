"""Shared-memory rings between one writer and one reader in another process.

The writer never blocks on them: a full ring overwrites its oldest rows, and the reader
counts what it lost. Rows are float64. Used by the controller's loop and its telemetry
logger (abs_hil/runtime/telemetry.py, abs_hil/runtime/logger.py) and by the emulator's firmware loop and
its live-truth process (rig_sim/live_truth.py): the side that must keep time only writes.

The header's three slots: rows written, the writer's "done" flag, the reader's "ready" flag.
"""

from __future__ import annotations

import os
import secrets
import struct
import subprocess
import time
from collections.abc import Sequence
from multiprocessing import resource_tracker, shared_memory
from pathlib import Path

import numpy as np

ROWS_WRITTEN, DONE, READY = 0, 1, 2   # the header's slots
SEGMENT_PREFIX = "abs_hil_"           # every ring's name in /dev/shm starts so


class Ring:
    """Fixed-size ring of float64 rows in shared memory: one writer, one reader."""

    def __init__(self, rows: int, columns: int, name: str | None = None):
        size = 8 * (3 + rows * columns)
        self.shm = _create(size) if name is None else shared_memory.SharedMemory(name=name, size=size)
        if name is not None:
            # Attaching registers the segment with this process's resource tracker, which
            # would unlink it when the reader exits (Python < 3.13 has no track=False).
            resource_tracker.unregister(self.shm._name, "shared_memory")  # type: ignore[attr-defined]  # its /name
        buf = np.ndarray((3 + rows * columns,), dtype=np.float64, buffer=self.shm.buf)
        self.header = buf[:3]          # [ROWS_WRITTEN, DONE, READY]
        self.data = buf[3:].reshape(rows, columns)
        self.rows = rows
        self._count = 0
        # A row packed straight into the segment: half the cost of numpy's row assignment,
        # which was a twentieth of a lockstep run's CPU (a trace row and two or three frames a cycle).
        self._pack_into = struct.Struct(f"={columns}d").pack_into
        self._row_bytes = 8 * columns
        self._buf: memoryview = self.shm.buf  # type: ignore[assignment]  # None only once closed
        if name is None:
            self.header[:] = 0.0

    def push(self, row: Sequence[float]) -> None:
        self._pack_into(self._buf, 24 + self._row_bytes * (self._count % self.rows), *row)
        self._count += 1
        self.header[ROWS_WRITTEN] = self._count   # after the data: x86 keeps stores in order

    def close(self) -> None:
        for view in ("header", "data", "_buf"):  # no view of the segment may outlive it (closing twice: a no-op)
            self.__dict__.pop(view, None)
        self.shm.close()

    def unlink(self) -> None:
        """Remove the segment (the writer, once the reader is done with it)."""
        try:
            self.shm.unlink()  # the segment first, then the resource tracker's record of it
        except OSError:
            _remove(self.shm.name)  # the tracker was gone (BrokenPipeError): the segment may be too


def _create(size: int) -> shared_memory.SharedMemory:
    # Named here, so that it can be removed if SharedMemory fails after making it: it tells
    # the resource tracker last, and a tracker that could not start (an interpreter this
    # user may not run) raised BrokenPipeError with the segment made and its name lost.
    name = f"{SEGMENT_PREFIX}{os.getpid()}_{secrets.token_hex(4)}"  # ring_creator reads the pid back
    try:
        return shared_memory.SharedMemory(name=name, create=True, size=size)
    except OSError:
        _remove(name)
        raise


def reader_ready(ring: Ring, reader: subprocess.Popen[str], timeout_s: float) -> bool:
    """Wait until the reader process has set the ring's READY flag: False if it exited or
    the time ran out first (the caller stops it and says why)."""
    deadline = time.monotonic() + timeout_s
    while ring.header[READY] != 1.0:
        if reader.poll() is not None or time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def ring_creator(name: str) -> int | None:
    """The process id that made the ring of this /dev/shm name; None for any other name."""
    prefix, _, rest = name.partition(SEGMENT_PREFIX)
    pid = rest.split("_", 1)[0]
    return int(pid) if not prefix and pid.isdigit() else None


def _remove(name: str) -> None:
    Path("/dev/shm", name).unlink(missing_ok=True)  # where Linux keeps POSIX shared memory


class RingReader:
    """The reader's side: the rows written since the last drain, and how many were lost."""

    def __init__(self, ring: Ring):
        self.ring = ring
        self.rows_read = 0
        self.lost = 0

    def drain(self) -> np.ndarray:
        """The new rows as one copied block, oldest first (overwritten ones are counted)."""
        ring = self.ring
        head = int(ring.header[ROWS_WRITTEN])
        start = self.rows_read
        if head - start > ring.rows:
            self.lost += head - start - ring.rows
            start = head - ring.rows
        self.rows_read = head
        a, b = start % ring.rows, head % ring.rows
        if head == start:
            return ring.data[:0].copy()
        if a < b:
            return ring.data[a:b].copy()
        return np.concatenate((ring.data[a:], ring.data[:b]))
