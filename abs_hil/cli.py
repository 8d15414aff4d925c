"""`abs-hil`: the controller's command line."""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="abs-hil",
        description="Neuro-fuzzy ABS slip controller (Topalov et al., 2011) for a two-wheel "
                    "laboratory rig.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sim = sub.add_parser(
        "simulate", help="software-in-the-loop run of the paper's simulation (no bus)",
        description="Closed loop at the 1 ms sample time against the rig physics in this "
                    "process. Writes summary.json, trace.csv and the paper's figures (PNG) "
                    "to the run folder.")
    sim.add_argument("--config", default="configs/paper_sim.yaml",
                     help="SIL config (default configs/paper_sim.yaml; configs/rig_sim.yaml "
                          "for rig fidelity)")
    sim.add_argument("--controller", choices=("nffc+pd", "pd"), default=None,
                     help="override the config's controller: NFFC with PD, or PD alone")
    sim.add_argument("--out", default=None, metavar="DIR",
                     help="run folder (default: a new timestamped folder under runs/)")
    sim.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "simulate":
        return _simulator()(args)
    raise AssertionError(args.command)


def _simulator():
    # The SIL harness composes controller and rig physics; abs_hil must not import the
    # emulator, so the harness plugs in through an entry point.
    found = entry_points(group="abs_hil.simulators", name="sil")
    if not found:
        print("abs-hil simulate: the SIL harness is not installed (entry point "
              "abs_hil.simulators:sil); reinstall the project with 'make venv'", file=sys.stderr)
        raise SystemExit(2)
    return next(iter(found)).load()


if __name__ == "__main__":
    sys.exit(main())
