"""`abs-hil export RUN_DIR --to FORMAT`: a finished run's folder in a format the lab's
own tools open. Offline, never in the loop.

The folder is read and checked whole first (abs_hil/records/run_folder.py); the file is written
under a temporary name beside its destination and renamed into place only when whole,
so a refused or failed export leaves nothing behind.
"""

from __future__ import annotations

import importlib
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from firmware_protocol import no_asammdf

if TYPE_CHECKING:  # the folder's reader loads with the command, not with the CLI's parser
    from abs_hil.records.run_folder import RunFolder


class ExportUnavailable(RuntimeError):
    """The format's library is not installed (the `export` extra)."""


@dataclass(frozen=True)
class Format:
    """An export format: where it goes by default and which module writes it (cf. python-can's
    MESSAGE_WRITERS). Modules load with the command, not with the CLI's parser."""

    default_name: str              # in the run folder (parquet: a folder)
    module: str                    # abs_hil.export.<module>
    writer: str                    # its function (run: RunFolder, out: Path) -> None
    needs: tuple[str, ...] = ()    # libraries of the export extra it imports


# The formats: their one table (`--to`'s choices, default names, writers).
FORMATS = {
    "mf4": Format("run.mf4", "mf4", "write_mf4", ("asammdf",)),
    "mat": Format("run.mat", "mat", "write_mat", ("scipy.io",)),
    "blf": Format("run.blf", "vector", "write_blf"),
    "asc": Format("run.asc", "vector", "write_asc"),
    "parquet": Format("run.parquet", "parquet", "write_parquet"),
}


def _writer(fmt: str) -> Callable[[RunFolder, Path], None]:
    spec = FORMATS[fmt]
    try:
        for library in spec.needs:
            if library == "asammdf":
                no_asammdf.allow()  # the runtime's processes keep it out; an export may load it
            importlib.import_module(library)
    except ImportError as exc:
        raise ExportUnavailable(f"--to {fmt} needs {exc.name}, of the export extra: "
                                "pip install -e '.[export]' (make venv installs it)") from None
    writer: Callable[[RunFolder, Path], None] = getattr(importlib.import_module(f"abs_hil.export.{spec.module}"),
                                                        spec.writer)
    return writer


def export(run_dir: Path, fmt: str, out: Path | None = None, force: bool = False) -> Path:
    """Writes the export and returns its path. UnreadableRunFolder (also for an `out` that
    exists without `force`), MatTooLarge and ExportUnavailable say why not in one line."""
    from abs_hil.records.run_folder import UnreadableRunFolder, read_run_folder
    if fmt not in FORMATS:
        raise UnreadableRunFolder(f"--to {fmt}: not a format; allowed: {', '.join(FORMATS)}")
    out = out if out is not None else run_dir / FORMATS[fmt].default_name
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
