"""Keeps asammdf out of the runtime's processes: imported, for its effect, by each entry
point that imports python-can (abs-hil, rig-sim, the live-truth sender) before it does.

python-can imports asammdf at `import can` whenever it is installed (for its MF4 reader and
writer, which the runtime never uses), and that import costs each process about half a
second of CPU at start (docs/results.md, export). Marked absent here, python-can skips it;
`abs-hil export --to mf4` lets it in again (allow) before it imports asammdf itself.
Library users who import the packages are not affected: only these entry points import it.
"""

from __future__ import annotations

import sys

if "asammdf" not in sys.modules and "can" not in sys.modules:
    sys.modules["asammdf"] = None  # type: ignore[assignment]  # the import system's "absent" mark


def allow() -> None:
    """Undoes the mark, so that `import asammdf` loads it."""
    if "asammdf" in sys.modules and sys.modules["asammdf"] is None:
        del sys.modules["asammdf"]
