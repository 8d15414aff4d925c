"""`abs-hil identify`: the identification experiments, one run folder each, through the
same arm gate, supervised loop and safe state as `abs-hil run`.

Each experiment is an ordinary run whose config names its program (abs_hil/programs.py)
and has the program's own time limit and number of descents; the plan is printed before
anything is sent, and the first experiment that does not end STOPPED ends the
identification (its run ended with the safe command, as every run does). `rig-sim fit`
then reads the folders (docs/model.md, "Identifying your rig").
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from firmware_protocol.files import write_text_atomic
from firmware_protocol.identification import EXPERIMENTS

from . import hil
from .arming import Clearance
from .commands import START_FAILURES, _resolved, _start_failed, rerun_options
from .config import HilConfig
from .exitcodes import EXIT_OK, EXIT_USAGE
from .programs import PROGRAMS
from .runs import default_run_dir

IDENTIFY_JSON = "identify.json"


def experiment_config(cfg: HilConfig, name: str) -> HilConfig:
    """`cfg` running experiment `name`: its program, descents and time limit."""
    spec = PROGRAMS[name]
    return dataclasses.replace(cfg, experiment=dataclasses.replace(
        cfg.experiment, program=name, descents=spec.descents, max_duration_s=spec.time_limit_s, repeat=False))


def parse_experiments(text: str | None) -> list[str]:
    """--experiments: names from EXPERIMENTS, comma-separated (ValueError naming a bad one)."""
    if text is None:
        return list(EXPERIMENTS)
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in PROGRAMS]
    if bad or not names:
        raise ValueError(f"--experiments {text!r}: {', '.join(bad) or 'none given'} unknown, allowed: "
                         f"{', '.join(EXPERIMENTS)} (comma-separated)")
    if len(set(names)) != len(names):
        raise ValueError(f"--experiments {text!r}: a name is given twice")
    return names


def plan_text(names: list[str], cfg: HilConfig, out: Path, armed: bool) -> str:
    ex = cfg.experiment
    total = sum(PROGRAMS[n].expected_s for n in names)
    lines = [f"identification plan: {len(names)} experiments, about {total / 60:.1f} min of rig time "
             f"(the emulator's maker plant), into {out}",
             f"  spin-up speed {ex.spin_up_speed_kmh:g} km/h (drive off), minimum speed {ex.min_speed_kmh:g} km/h "
             f"(full brake), overspeed limit {ex.overspeed_kmh:g} km/h; a wheel locked with the brake released "
             f"or any fault ends it with the safe command",
             *(f"  {PROGRAMS[n].plan_line()}" for n in names),
             f"  on {cfg.bus.describe()}" + (" (armed: a real rig)" if armed else "")]
    return "\n".join(lines)


def identify(args: argparse.Namespace) -> int:
    try:
        names = parse_experiments(args.experiments)
    except ValueError as exc:
        print(f"abs-hil identify: {exc}", file=sys.stderr)
        return EXIT_USAGE
    clearances: list[Clearance] = []
    for name in names:  # every experiment through the gate before the first one starts
        cleared = _resolved("identify", args, lambda cfg, n=name: experiment_config(  # type: ignore[misc]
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
            code = hil.run(clearance, run_dir, rerun=rerun_options(args))
        except START_FAILURES as exc:
            code = _start_failed("identify", exc)
            runs.append({"experiment": name, "folder": name, "exit": code, "result": f"did not start: {exc}"})
            break
        summary = json.loads((run_dir / "summary.json").read_text())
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
