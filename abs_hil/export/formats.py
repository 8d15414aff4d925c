"""`abs-hil export RUN_DIR --to FORMAT`: a finished run's folder in a format the lab's
own tools open. Offline, never in the loop.

The folder is read and checked whole first (abs_hil/records/run_folder.py); the file is written
under a temporary name beside its destination and renamed into place only when whole,
so a refused or failed export leaves nothing behind.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from firmware_protocol import no_asammdf

if TYPE_CHECKING:  # the folder's reader loads with the command, not with the CLI's parser
    from abs_hil.records.run_folder import RunFolder


class ExportUnavailable(RuntimeError):
    """The format's library is not installed (the `export` extra)."""


def _writer(fmt: str) -> Callable[[RunFolder, Path], None]:
    try:
        if fmt == "mf4":
            no_asammdf.allow()
            import asammdf  # noqa: F401

            from abs_hil.export.mf4 import write_mf4
            return write_mf4
        if fmt == "mat":
            import scipy.io  # noqa: F401

            from abs_hil.export.mat import write_mat
            return write_mat
    except ImportError as exc:
        raise ExportUnavailable(f"--to {fmt} needs {exc.name}, of the export extra: "
                                "pip install -e '.[export]' (make venv installs it)") from None
    from abs_hil.export.parquet import write_parquet
    from abs_hil.export.vector import write_asc, write_blf
    return {"blf": write_blf, "asc": write_asc, "parquet": write_parquet}[fmt]


# The formats and the name each takes by default in the run folder (parquet: a folder).
FORMATS = {"mf4": "run.mf4", "mat": "run.mat", "blf": "run.blf", "asc": "run.asc", "parquet": "run.parquet"}


def export(run_dir: Path, fmt: str, out: Path | None = None, force: bool = False) -> Path:
    """Writes the export and returns its path. UnreadableRunFolder (also for an `out` that
    exists without `force`), MatTooLarge and ExportUnavailable say why not in one line."""
    from abs_hil.records.run_folder import UnreadableRunFolder, read_run_folder
    if fmt not in FORMATS:
        raise UnreadableRunFolder(f"--to {fmt}: not a format; allowed: {', '.join(FORMATS)}")
    out = out if out is not None else run_dir / FORMATS[fmt]
    if out.exists() and not force:
        raise UnreadableRunFolder(f"{out}: exists; give --force to replace it, or another --out")
    if not out.parent.is_dir():
        raise UnreadableRunFolder(f"{out.parent}: no such folder for --out")
    write = _writer(fmt)
    run = read_run_folder(run_dir)
    partial = out.with_name(f".{out.stem}.partial-{os.getpid()}{out.suffix}")  # asammdf keeps a suffix
    try:
        write(run, partial)
        _replace(partial, out)
    finally:
        _remove(partial)
    return out


def _replace(partial: Path, out: Path) -> None:
    if partial.is_dir():  # parquet: a folder, which os.replace cannot put over another
        if out.exists():
            _remove(out)
        partial.rename(out)
    else:
        os.replace(partial, out)


def _remove(path: Path) -> None:
    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists():
        path.unlink()
