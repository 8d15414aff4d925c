"""`abs-hil simulate`: its parser here, its work in the SIL harness (entry point abs_hil.simulators:sil)."""

from __future__ import annotations

import argparse

from abs_hil.commands.options import Commands, add_out, add_rerun, plugin
from abs_hil.control.controller import CONTROLLER_MODES
from firmware_protocol.yamlconfig import add_set_option


def add_parser(sub: Commands) -> None:
    sim = sub.add_parser(
        "simulate", help="software-in-the-loop run of the paper's simulation (no bus)",
        description="Closed loop at the 1 ms sample time against the rig physics in this "
                    "process. Writes summary.json, trace.csv and the paper's figures (PNG) "
                    "to the run folder.")
    sim.add_argument("--config", default=None,
                     help="SIL config (default configs/paper_sim.yaml; configs/rig_sim.yaml "
                          "for rig fidelity; with --experiment a HIL config, default the built-in one)")
    add_set_option(sim)
    sim.add_argument("--experiment", action="store_true",
                     help="run the rig experiment of 'abs-hil run' in one process instead: the same "
                          "loop and emulator firmware in one thread, each command handed straight "
                          "to the emulator (lockstep)")
    sim.add_argument("--controller", choices=CONTROLLER_MODES, default=None,
                     help="override the config's controller: NFFC with PD (the paper's), or a "
                          "baseline: PD alone, PID with anti-windup, the bang-bang relay")
    add_out(sim, "run")
    sim.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    add_rerun(sim)
    sim.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    return plugin("sil")(args)
