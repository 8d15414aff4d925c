"""Shared-memory rings between the loop (one writer) and the logger process (one reader).

The loop never blocks on them: a full ring overwrites its oldest rows, and the reader
counts what it lost. Rows are float64: the trace ring holds `HilRow`s, the frames ring
`FRAME_COLUMNS`.
"""

from __future__ import annotations

import os
import secrets
import struct
from multiprocessing import resource_tracker, shared_memory
from pathlib import Path

import numpy as np

# t_kernel: the interface's own receive timestamp (python-can's msg.timestamp: the kernel's
# software timestamp on SocketCAN and on the host-local udp_multicast bus, hop_limit 0), wall
# clock; 0 where it gives none.
FRAME_COLUMNS = ("t_mono", "t_kernel", "frame_id", "is_rx", "dlc", *(f"b{i}" for i in range(8)))
EXTENDED_ID_FLAG = 0x8000_0000  # frame_id | this: a 29-bit identifier (the contract uses 11-bit ones)
_PAD = (0,) * 8


def frame_row(t_mono: float, frame_id: int, data: bytes, is_rx: bool, t_kernel: float = 0.0) -> tuple:
    return (t_mono, t_kernel, frame_id, is_rx, len(data), *data, *_PAD[len(data):])


class Ring:
    """Fixed-size ring of float64 rows in shared memory: one writer, one reader."""

    def __init__(self, rows: int, columns: int, name: str | None = None):
        size = 8 * (3 + rows * columns)
        self.shm = _create(size) if name is None else shared_memory.SharedMemory(name=name, size=size)
        if name is not None:
            # Attaching registers the segment with this process's resource tracker, which
            # would unlink it when the reader exits (Python < 3.13 has no track=False).
            resource_tracker.unregister(self.shm._name, "shared_memory")
        buf = np.ndarray((3 + rows * columns,), dtype=np.float64, buffer=self.shm.buf)
        self.header = buf[:3]          # [rows written, done flag, logger ready]
        self.data = buf[3:].reshape(rows, columns)
        self.rows = rows
        self._count = 0
        # A row packed straight into the segment: half the cost of numpy's row assignment,
        # which was a twentieth of a lockstep run's CPU (a trace row and two or three frames a cycle).
        self._pack_into = struct.Struct(f"={columns}d").pack_into
        self._row_bytes = 8 * columns
        self._buf = self.shm.buf
        if name is None:
            self.header[:] = 0.0

    def push(self, row) -> None:
        self._pack_into(self._buf, 24 + self._row_bytes * (self._count % self.rows), *row)
        self._count += 1
        self.header[0] = self._count   # after the data: x86 keeps stores in order

    def close(self) -> None:
        self.header = self.data = self._buf = None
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
    name = f"abs_hil_{os.getpid()}_{secrets.token_hex(4)}"
    try:
        return shared_memory.SharedMemory(name=name, create=True, size=size)
    except OSError:
        _remove(name)
        raise


def _remove(name: str) -> None:
    Path("/dev/shm", name).unlink(missing_ok=True)  # where Linux keeps POSIX shared memory


class RingReader:
    """The reader's side: the rows written since the last drain, and how many were lost."""

    def __init__(self, ring: Ring):
        self.ring = ring
        self.done = 0
        self.lost = 0

    def drain(self) -> np.ndarray:
        """The new rows as one copied block, oldest first (overwritten ones are counted)."""
        ring = self.ring
        head = int(ring.header[0])
        start = self.done
        if head - start > ring.rows:
            self.lost += head - start - ring.rows
            start = head - ring.rows
        self.done = head
        a, b = start % ring.rows, head % ring.rows
        if head == start:
            return ring.data[:0].copy()
        if a < b:
            return ring.data[a:b].copy()
        return np.concatenate((ring.data[a:], ring.data[:b]))
