"""`abs-hil soak`: the experiment back to back, every process's resources watched."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from abs_hil.commands.options import Commands, add_arm, add_junit, add_out, add_rerun, rerun_options
from abs_hil.exitcodes import EXIT_EXPECTATIONS, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from abs_hil.records.runs import default_run_dir
from firmware_protocol.yamlconfig import add_set_option


def add_parser(sub: Commands) -> None:
    soak = sub.add_parser(
        "soak", help="the experiment back to back for M minutes, watching every process's memory and files",
        description="Runs the default experiment (abs-hil run) again and again until --minutes have passed, "
                    "each in its own folder, while a sampler process records once a second the resident "
                    "memory and open file descriptors of this process and of each run's rig-sim and logger, "
                    "and the shared-memory segments (samples.csv). Prints how they grew, the telemetry rows "
                    f"and frames lost and how every run ended; writes soak.json. Exit {EXIT_OK} when every run "
                    f"reached STOPPED ({EXIT_EXPECTATIONS} if some failed their expectations), {EXIT_FAULT} otherwise, "
                    f"{EXIT_INTERRUPTED} when interrupted.")
    soak.add_argument("--minutes", type=float, default=30.0, help="how long (default 30); the last run finishes")
    soak.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                      help="realtime (default) or lockstep: the same processes without the timing")
    soak.add_argument("--config", default=None, metavar="YAML", help="HIL config (default: the built-in one)")
    add_set_option(soak)
    add_arm(soak)
    add_out(soak, "soak")
    add_junit(soak)
    add_rerun(soak)
    soak.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    """The experiment back to back for --minutes; the resource report is the result."""
    from abs_hil.commands.launch import START_FAILURES, quiet, resolved, series_result, start_failed
    from abs_hil.series.soak import format_report, run_soak
    if not args.minutes > 0:
        print(f"abs-hil soak: --minutes {args.minutes:g}: must be more than 0", file=sys.stderr)
        return EXIT_USAGE
    clearance = resolved("soak", args, quiet)  # before the sampler or any run starts
    if isinstance(clearance, int):
        return clearance
    out = Path(args.out) if args.out else default_run_dir("soak")
    try:
        report = run_soak(args.minutes, out, clearance, rerun_options(args))
    except START_FAILURES as exc:
        return start_failed("soak", exc)
    return series_result("soak", out, report, format_report(report), args.junit)
