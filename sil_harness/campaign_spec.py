"""A campaign file: which runs, as overrides of one base config, each keyed by a hash.

    name: gain-sweep
    kind: sil                      # sil (abs-hil simulate) or experiment (simulate --experiment)
    base: configs/paper_sim.yaml   # the config every run starts from (experiment: a HIL config)
    emulator: null                 # experiment only: the emulator's config (default: built-in)
    grid:                          # every combination of these values ...
      controller.kp_nm: [30, 60, 120]
    runs:                          # ... for each of these runs (default: one, no overrides)
      - {label: PD alone, controller.mode: pd}

Keys are dotted paths into the run's config; an experiment's start with `hil.` or
`emulator.`. Every run is built and validated before anything starts, so a bad key or
value is one line naming it.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from abs_hil.config import HilConfig, with_emulator_file
from firmware_protocol.yamlconfig import ConfigError, build, load_yaml, set_key
from rig_sim.config import EmulatorConfig

from .config import SilConfig
from .emulator_config import emulator_config

KINDS = ("sil", "experiment")
_TOP_KEYS = ("name", "kind", "base", "emulator", "grid", "runs", "expect")


@dataclass(frozen=True)
class CampaignRun:
    id: str                  # hash of the effective config: the same run has the same id anywhere
    label: str
    overrides: dict[str, Any]
    kind: str
    data: dict[str, Any]     # the effective config as plain data (experiment: {"hil": ..., "emulator": ...})


@dataclass(frozen=True)
class Campaign:
    name: str
    kind: str
    source: str
    runs: tuple[CampaignRun, ...]


MAX_RUNS = 100_000  # a grid above this is refused before anything is built (abs-hil campaign --max-runs)


def load_campaign(path: str, max_runs: int = MAX_RUNS, sets: Sequence[tuple[str, Any]] = ()) -> Campaign:
    """The campaign file's runs; `sets` (--set) change its base, the runs' own keys and the grid's win."""
    raw = load_yaml(path)
    source = str(path)
    unknown = sorted(set(raw) - set(_TOP_KEYS))
    if unknown:
        raise ConfigError(f"{source}: {unknown[0]}: unknown key, allowed: {', '.join(_TOP_KEYS)}")
    kind = raw.get("kind", "sil")
    if kind not in KINDS:
        raise ConfigError(f"{source}: kind: {kind!r} is not allowed, allowed: {', '.join(map(repr, KINDS))}")
    grid = raw.get("grid") or {}
    listed = raw.get("runs") or [{}]
    if not isinstance(grid, dict) or not all(isinstance(v, list) and v for v in grid.values()):
        raise ConfigError(f"{source}: grid: expected a mapping of keys to non-empty lists of values")
    if not isinstance(listed, list) or not all(isinstance(r, dict) for r in listed):
        raise ConfigError(f"{source}: runs: expected a list of mappings of keys to values")
    count = math.prod(len(v) for v in grid.values()) * len(listed)  # before any run is built or validated
    if count > max_runs:
        raise ConfigError(f"{source}: {count:,} runs ({' x '.join(str(len(v)) for v in grid.values())} grid values "
                          f"x {len(listed)} listed runs), more than the limit {max_runs:,}: shrink the grid or "
                          "raise --max-runs")
    base = _base(raw, kind, source)
    if raw.get("expect") is not None:  # for every run: the base config's own expect block
        _set(base, "expect" if kind == "sil" else "hil.expect", raw["expect"], f"{source}: expect", kind)
    for key, value in sets:
        _set(base, key, value, f"{source}: --set", kind)
    runs, seen = [], set()
    for n, (entry, combo) in enumerate(itertools.product(listed, itertools.product(*grid.values()))):
        overrides = {k: v for k, v in entry.items() if k != "label"} | dict(zip(grid, combo, strict=True))
        where = f"{source}: run {n + 1} ({', '.join(f'{k}={v}' for k, v in overrides.items()) or 'base'})"
        run = make_run(kind, base, overrides, str(entry.get("label", "")), where)
        if run.id not in seen:
            seen.add(run.id)
            runs.append(run)
    return Campaign(str(raw.get("name") or Path(path).stem), kind, source, tuple(runs))


def make_run(kind: str, base: dict, overrides: dict[str, Any], label: str, where: str) -> CampaignRun:
    """One run: the base config data with the overrides set, validated, keyed by its hash."""
    data = copy.deepcopy(base)
    for key, value in overrides.items():
        _set(data, key, value, where, kind)
    effective = _effective(kind, data, where)
    run_id = hashlib.sha256(json.dumps(effective, sort_keys=True, default=str).encode()).hexdigest()[:12]
    return CampaignRun(run_id, label, overrides, kind, data)


def build_sil_config(data: dict, where: str = "campaign run") -> SilConfig:
    """A `sil` run's config object."""
    return build(SilConfig, data, where)


def build_experiment_configs(data: dict, where: str = "campaign run") -> tuple[HilConfig, EmulatorConfig]:
    """An `experiment` run's config objects."""
    hil = build(HilConfig, with_emulator_file(data["hil"]), where + ": hil")
    return hil, emulator_config(hil, where, below=data["emulator"])


def _base(raw: dict, kind: str, source: str) -> dict:
    folder = Path(source).parent
    def read(key: str, required: bool) -> dict:
        value = raw.get(key)
        if value is None:
            if required:
                raise ConfigError(f"{source}: {key}: required key is missing")
            return {}
        for candidate in (Path(value), folder / value):
            if candidate.exists():
                return load_yaml(candidate)
        raise ConfigError(f"{source}: {key}: {value}: file not found")
    if kind == "sil":
        return read("base", required=True)
    return {"hil": read("base", required=False), "emulator": read("emulator", required=False)}


def _set(data: dict, key: str, value: Any, where: str, kind: str) -> None:
    if kind == "experiment" and key.split(".")[0] not in ("hil", "emulator"):
        raise ConfigError(f"{where}: {key}: an experiment's keys start with 'hil.' or 'emulator.'")
    set_key(data, key, value, where)


def _effective(kind: str, data: dict, where: str) -> Any:
    built = build_sil_config(data, where) if kind == "sil" else build_experiment_configs(data, where)
    return [dataclasses.asdict(c) for c in built] if isinstance(built, tuple) else dataclasses.asdict(built)
