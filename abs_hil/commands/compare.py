"""`abs-hil compare`: its parser here, its work in the SIL harness (entry point abs_hil.simulators:compare)."""

from __future__ import annotations

import argparse

from abs_hil.commands.options import Commands, add_cluster, add_out, plugin


def add_parser(sub: Commands) -> None:
    comp = sub.add_parser(
        "compare", help="NFFC+PD against PD, PID and the relay on the same scenarios: one table and a bar plot",
        description="Runs every controller mode on five scenarios (the HIL experiment in lockstep on the rig "
                    "curve; the SIL on the paper's three roads at rig fidelity, configs/rig_sim.yaml; a road "
                    "change mid-brake; the emulator on the manual parameters; 5 % of commands lost) through "
                    "the campaign engine, then prints the table of slip RMS error, PD share, chatter and stop "
                    "distance over the ideal stop (second half of each reference phase), and writes it to "
                    "DIR/compare.md with a bar plot DIR/compare.png. Run it again on the same DIR to finish "
                    "an interrupted one. Exit codes as for campaign.")
    add_out(comp, "compare")
    comp.add_argument("--params", default=None, metavar="NAME|FILE",
                      help="also run the HIL and the SIL on this plant (a parameter file, what rig-sim fit "
                           "writes, or manual/maker) beside the nominal scenarios")
    add_cluster(comp)
    comp.add_argument("--quiet", action="store_true", help="no progress bar")
    comp.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    return plugin("compare")(args)
