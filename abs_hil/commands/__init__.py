"""`abs-hil`'s commands, one module each (cf. cantools/subparsers): `add_parser(sub)` adds its
parser and sets `func` to its `main(args) -> exit code`. A module imports at its top only
what its parser needs; `main` imports the rest, so `abs-hil --help` and the SIL commands do
not load the HIL stack."""

from __future__ import annotations

import importlib
from types import ModuleType

# In the order `abs-hil --help` lists them.
COMMANDS = ("simulate", "run", "identify", "campaign", "compare", "show", "replay", "summarize", "export", "report",
            "bench", "soak")


def command_modules() -> list[ModuleType]:
    return [importlib.import_module(f"abs_hil.commands.{name}") for name in COMMANDS]
