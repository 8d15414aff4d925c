"""Build a shared library from C sources on first use, into the user's own cache.

$XDG_CACHE_HOME/abs-hil, else ~/.cache/abs-hil; keyed by the sources, the headers it
includes, the flags and the compiler, so a changed source builds afresh and two processes
building at once both end with a whole library (renamed into place).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path


def compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def build_shared(name: str, sources: tuple[Path, ...], headers: tuple[Path, ...], include_dirs: tuple[Path, ...],
                 flags: tuple[str, ...]) -> tuple[Path | None, str]:
    """(the library, '') or (None, why not)."""
    cc = compiler()
    if cc is None:
        return None, "no C compiler (cc) on this machine"
    key = hashlib.sha256()
    for path in (*sources, *headers):
        key.update(path.read_bytes())
    key.update(" ".join((cc, *flags)).encode())
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "abs-hil"
    lib = cache / f"{name}-{key.hexdigest()[:16]}.so"
    if lib.exists():
        return lib, ""
    try:
        cache.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=cache) as tmp:
            out = Path(tmp) / lib.name
            built = subprocess.run([cc, *flags, *(f"-I{d}" for d in include_dirs), "-o", str(out),
                                    *map(str, sources), "-lm"], capture_output=True, text=True)
            if built.returncode != 0:
                return None, f"{cc} could not build {sources[0].name}: {' '.join(built.stderr.split())[:300]}"
            os.replace(out, lib)  # whole or not at all
    except OSError as exc:
        return None, f"cannot build into {cache}: {exc.strerror}"
    return lib, ""
