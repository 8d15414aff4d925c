"""`abs-hil`: the controller's command line; each command is a module of abs_hil/commands/."""

from __future__ import annotations

import argparse
import sys

import firmware_protocol.no_asammdf  # noqa: F401  # before python-can: see that module
from abs_hil.commands import command_modules
from firmware_protocol.diagnostics import show_project_logs


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="abs-hil",
        description="Neuro-fuzzy ABS slip controller (Topalov et al., 2011) for a two-wheel "
                    "laboratory rig.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in command_modules():
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    show_project_logs()  # diagnostics on stderr
    args = build_parser().parse_args(argv)
    code: int = args.func(args)
    return code


if __name__ == "__main__":
    sys.exit(main())
