"""`abs-hil identify`: the identification experiments one after another, each a run of its own."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from abs_hil.commands.options import Commands, add_arm, add_out, add_rerun, rerun_options
from abs_hil.exitcodes import EXIT_OK, EXIT_USAGE
from abs_hil.records.runs import default_run_dir
from firmware_protocol.files import write_text_atomic
from firmware_protocol.yamlconfig import add_set_option

if TYPE_CHECKING:
    from abs_hil.safety.arming import Clearance


def add_parser(sub: Commands) -> None:
    from abs_hil.safety.programs import PROGRAMS
    from firmware_protocol.identification import EXPERIMENTS, HELD_OUT
    listing = "; ".join(f"{n} ({PROGRAMS[n].identifies}, about {PROGRAMS[n].expected_s:.0f} s)" for n in EXPERIMENTS)
    total = sum(p.expected_s for p in PROGRAMS.values())
    ident = sub.add_parser(
        "identify", help="identification experiments on the rig (or the emulator), for rig-sim fit",
        description="Runs the identification experiments one after another, each an abs-hil run of its own "
                    "(DIR/NAME: trace, can.log, summary, truth when emulated) through the same arm gate, "
                    "supervisor and safe state, within the firmware's state machine: the drive only while "
                    "spinning up (the firmware switches it off at the spin-up speed, far below the overspeed "
                    "trip), the brake only while braking, full brake below the minimum speed. The plan is "
                    "printed before anything is sent; each experiment has its own time limit (twice its "
                    "expected duration), and a fault, a wheel that stays locked, a trip or a lost link ends "
                    f"it with the safe command and ends the identification. The experiments: {listing}; "
                    f"about {total / 60:.1f} min in all on the emulator. {HELD_OUT} is held out by the fit. "
                    f"Then: rig-sim fit DIR --out params.yaml. Exit codes as for run.")
    ident.add_argument("--experiments", default=None, metavar="NAME,...",
                       help=f"which, in this order (default all: {','.join(EXPERIMENTS)})")
    ident.add_argument("--config", default=None, metavar="YAML",
                       help="HIL config (default: the built-in one; configs/rig.yaml for the real rig)")
    add_set_option(ident)
    ident.add_argument("--clock", choices=("realtime", "lockstep"), default=None,
                       help="lockstep: against the emulator, as fast as the CPU allows and repeatable")
    add_out(ident, "identification")
    add_arm(ident)
    ident.add_argument("--quiet", action="store_true", help="no live status line")
    add_rerun(ident)
    ident.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from abs_hil.commands.launch import START_FAILURES, resolved, start_failed
    from abs_hil.runtime import hil
    from abs_hil.series.identify import IDENTIFY_JSON, experiment_config, parse_experiments, plan_text
    try:
        names = parse_experiments(args.experiments)
    except ValueError as exc:
        print(f"abs-hil identify: {exc}", file=sys.stderr)
        return EXIT_USAGE
    clearances: list[Clearance] = []
    for name in names:  # every experiment through the gate before the first one starts
        cleared = resolved("identify", args, lambda cfg, n=name: experiment_config(  # type: ignore[misc]
            dataclasses.replace(cfg, status_line=cfg.status_line and not args.quiet), n))
        if isinstance(cleared, int):
            return cleared
        clearances.append(cleared)
    out = Path(args.out) if args.out else default_run_dir("identify")
    if out.exists() and any(out.iterdir()):
        print(f"abs-hil identify: {out} exists and is not empty: give a new --out", file=sys.stderr)
        return EXIT_USAGE
    print(plan_text(names, clearances[0].config, out, clearances[0].armed), flush=True)
    runs: list[dict] = []
    code = EXIT_OK
    for name, clearance in zip(names, clearances, strict=True):
        run_dir = out / name
        try:
            outcome = hil.run(clearance, run_dir, rerun=rerun_options(args))
        except START_FAILURES as exc:
            code = start_failed("identify", exc)
            runs.append({"experiment": name, "folder": name, "exit": code, "result": f"did not start: {exc}"})
            break
        code, summary = outcome.code, outcome.summary
        duration = summary.get("cycles", 0) * clearance.config.period_s
        runs.append({"experiment": name, "folder": name, "exit": code, "result": summary.get("result", "?"),
                     "rig_time_s": round(duration, 3)})
        print(f"{name:12s} {summary.get('result', '?')}  {duration:.1f} s  {run_dir}", flush=True)
        if code != EXIT_OK:
            break
    not_run = names[len(runs):]
    write_text_atomic(out / IDENTIFY_JSON, json.dumps(
        {"experiments": names, "runs": runs, "not_run": not_run,
         "rig_time_s": round(sum(r.get("rig_time_s", 0.0) for r in runs), 3)}, indent=2) + "\n")
    if code != EXIT_OK:
        print(f"abs-hil identify: {runs[-1]['experiment']} ended {runs[-1]['result']}; "
              f"not run: {', '.join(not_run) or 'none'}", file=sys.stderr)
        return code
    print(f"identification done: {sum(r['rig_time_s'] for r in runs):.0f} s of rig time; "
          f"fit it with: rig-sim fit {out} --out params.yaml")
    return EXIT_OK
