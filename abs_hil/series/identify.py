"""`abs-hil identify`: the identification experiments, one run folder each, through the
same arm gate, supervised loop and safe state as `abs-hil run`.

Each experiment is an ordinary run whose config names its program (abs_hil/safety/programs.py)
and has the program's own time limit and number of descents; the plan is printed before
anything is sent, and the first experiment that does not end STOPPED ends the
identification (its run ended with the safe command, as every run does). `rig-sim fit`
then reads the folders (docs/model.md, "Identifying your rig").
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from abs_hil.config import HilConfig
from abs_hil.safety.programs import PROGRAMS
from firmware_protocol.identification import EXPERIMENTS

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
