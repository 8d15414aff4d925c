"""`abs-hil run`: the HIL run, the paper's rig experiment in a 1 ms loop over CAN."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from abs_hil.commands.options import Commands, add_arm, add_junit, add_out, add_rerun, rerun_options
from abs_hil.control.controller import CONTROLLER_MODES
from abs_hil.exitcodes import EXIT_EXPECTATIONS, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK, EXIT_UNAVAILABLE, EXIT_USAGE
from abs_hil.records.runs import default_run_dir
from abs_hil.runtime.rerun_options import RerunOptions
from firmware_protocol.yamlconfig import add_set_option

if TYPE_CHECKING:
    from abs_hil.safety.arming import Clearance


def add_parser(sub: Commands) -> None:
    run = sub.add_parser(
        "run", help="the HIL run: the paper's rig experiment in a 1 ms loop over CAN",
        description="Without arguments: starts rig-sim on the host-local bus, spins the road wheel "
                    "to 70 km/h, brakes with ABS (reference stepped up mid-brake, as in the paper's "
                    "§3.2), applies full brake below 3 m/s, waits for STOPPED, stops the emulator and "
                    f"prints a summary. Exit codes: {EXIT_OK} STOPPED, {EXIT_FAULT} fault (safe command sent), "
                    f"{EXIT_USAGE} bad config or arguments, {EXIT_INTERRUPTED} interrupted by "
                    "SIGINT/SIGTERM/SIGHUP in any phase (safe command sent), "
                    f"{EXIT_UNAVAILABLE} bus or real-time setup unavailable, {EXIT_EXPECTATIONS} STOPPED but the "
                    "config's expect: block failed (its last line says which).")
    run.add_argument("--config", default=None, metavar="YAML",
                     help="HIL config (default: built-in = configs/hil.yaml; configs/vcan0.yaml for "
                          "SocketCAN vcan0, configs/rig.yaml for the real rig on can0)")
    add_set_option(run)
    run.add_argument("--clock", choices=("realtime", "lockstep"), default=None,
                     help="lockstep: the emulator advances one period per command and the loop does "
                          "not wait, so the run is deterministic")
    run.add_argument("--controller", choices=CONTROLLER_MODES, default=None,
                     help="override the controller (as for simulate)")
    add_out(run, "run")
    add_junit(run)
    add_arm(run)
    run.add_argument("--quiet", action="store_true", help="no live status line")
    add_rerun(run)
    run.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from abs_hil.analysis.junit import Case, cases_of_run, write_junit
    from abs_hil.commands.launch import quiet, resolved
    clearance = resolved("run", args, quiet if args.quiet else None)
    if isinstance(clearance, int):
        return clearance
    out = Path(args.out) if args.out else default_run_dir("run")
    code, summary = _run(clearance, out, rerun_options(args))
    if args.junit:
        cases = (cases_of_run(out.name, summary) if summary is not None
                 else [Case(out.name, "run", f"the run did not start (exit {code})")])
        write_junit(Path(args.junit), "abs-hil run", cases)
    return code


def _run(clearance: Clearance, out: Path, rerun: RerunOptions) -> tuple[int, dict | None]:
    """The run, its summary printed; its exit code and summary (None when it did not start)."""
    from abs_hil.analysis.summary_text import format_hil_summary
    from abs_hil.analysis.verdict import failed_text
    from abs_hil.commands.launch import START_FAILURES, start_failed
    from abs_hil.runtime import hil
    try:
        outcome = hil.run(clearance, out, rerun=rerun)
    except START_FAILURES as exc:
        return start_failed("run", exc), None
    code, summary = outcome.code, outcome.summary
    print(format_hil_summary(summary))
    print(f"run folder: {out}")
    if "trace_missing" in summary:  # the run itself went on, but its record did not: never silent
        print(f"abs-hil run: {summary['trace_missing']}", file=sys.stderr)
    if code == EXIT_EXPECTATIONS:
        print(f"abs-hil run: {failed_text(summary['verdict'])}", file=sys.stderr)
    elif code:
        print(f"abs-hil run: {summary['result']}", file=sys.stderr)
    return code, summary
