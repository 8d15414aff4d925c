"""A per-cycle trace: rows collected in memory, written once as CSV at the end."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from firmware_protocol.files import AtomicFile


class Trace:
    def __init__(self, columns: tuple[str, ...]):
        self.columns = columns
        self.rows: list[tuple] = []

    def append(self, row: tuple) -> None:
        self.rows.append(row)

    def column(self, name: str) -> np.ndarray:
        i = self.columns.index(name)
        return np.array([r[i] for r in self.rows])

    def as_columns(self) -> dict[str, np.ndarray]:
        return {name: self.column(name) for name in self.columns}

    def write_csv(self, path: str | Path) -> None:
        """Through a temporary file, so a crash never leaves a half-written trace."""
        with AtomicFile(path, newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(self.columns)
            for row in self.rows:
                writer.writerow([v if isinstance(v, str) else f"{v:.9g}" for v in row])


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a trace CSV by name: float where every value is a number (nan included),
    else str.

    Parsed by Arrow's CSV reader (pyarrow comes with rerun-sdk), through the system
    allocator and on this thread alone: as Python strings, or through Arrow's own pool or
    its threads, each summary left a long-running process (abs-hil soak, a campaign worker)
    megabytes of heap it kept (docs/results.md, soak).
    """
    import pyarrow as pa
    import pyarrow.csv as pacsv
    table = pacsv.read_csv(path, read_options=pacsv.ReadOptions(use_threads=False),
                           convert_options=pacsv.ConvertOptions(strings_can_be_null=False),
                           memory_pool=pa.system_memory_pool())
    out = {}
    for name, column in zip(table.column_names, table.columns, strict=True):
        kind = column.type
        if pa.types.is_null(kind):  # every value nan
            out[name] = np.full(len(column), np.nan)
        elif pa.types.is_integer(kind) or pa.types.is_floating(kind) or pa.types.is_boolean(kind):
            out[name] = _numbers(column)
        else:
            out[name] = np.array(column.to_pylist())
    return out


def _numbers(column: Any) -> np.ndarray:
    """An Arrow number column as float64, read from its buffers. Not through to_numpy: that
    imports pandas wherever it is installed (the export extra brings it), 0.4 s and about
    50 MB more in every process that summarises a run."""
    import pyarrow as pa
    out = np.empty(len(column), dtype=np.float64)
    start = 0
    kind = column.type
    code = "f" if pa.types.is_floating(kind) else "u" if pa.types.is_unsigned_integer(kind) else "i"
    for chunk in column.chunks:
        n = len(chunk)
        validity, data = chunk.buffers()[:2]
        if pa.types.is_boolean(kind):
            values = np.unpackbits(np.frombuffer(data, np.uint8), bitorder="little")[chunk.offset:chunk.offset + n]
        else:
            width = kind.bit_width // 8
            values = np.frombuffer(data, dtype=np.dtype(f"{code}{width}"), count=n, offset=chunk.offset * width)
        out[start:start + n] = values
        if chunk.null_count:  # an empty cell: nan, as a CSV of numbers means it
            valid = np.unpackbits(np.frombuffer(validity, np.uint8), bitorder="little")[chunk.offset:chunk.offset + n]
            out[start:start + n][valid == 0] = np.nan
        start += n
    return out

