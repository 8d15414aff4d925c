"""A per-cycle trace: rows collected in memory, written once as CSV at the end."""

from __future__ import annotations

import csv
from pathlib import Path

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
    """Columns of a trace CSV by name; numeric where every value parses."""
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        data = list(zip(*reader)) or [()] * len(header)
    out = {}
    for name, values in zip(header, data):
        try:
            out[name] = np.array(values, dtype=float)
        except ValueError:
            out[name] = np.array(values)
    return out
