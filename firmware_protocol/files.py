"""Files that readers never see half-written: NAME.part, renamed to NAME when complete.

Shared by both sides (run folders, truth, traces), like yamlconfig and realtime.
"""

from __future__ import annotations

import os
from pathlib import Path


class AtomicFile:
    """A text file written as NAME.part and renamed to NAME on close(); discard() drops it.

    As a context manager it is renamed when the block ends normally, dropped otherwise.
    """

    def __init__(self, path: str | Path, newline: str | None = None):
        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".part")
        self.fh = open(self.tmp, "w", newline=newline)

    def write(self, text: str) -> int:
        return self.fh.write(text)

    def close(self) -> None:
        self.fh.close()
        os.replace(self.tmp, self.path)

    def discard(self) -> None:
        self.fh.close()
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> AtomicFile:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *_exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()


def write_text_atomic(path: str | Path, text: str) -> None:
    with AtomicFile(path) as fh:
        fh.write(text)
