"""The plant a parameter set gives the physics: the rig's parameters, its drive motor and
its own friction surface, by a published set's name or from a parameter file.

`params: manual` or `params: maker` (rig_sim/params.py) keep working everywhere a
parameter set is named (rig-sim, its open-loop runs, the SIL's plant, campaigns); a path
to a YAML file is a rig of the user's own, for instance what a fit wrote:

```yaml
base: maker                 # the published set it starts from (default maker)
rig:                        # RigParams fields, each optional: the base's value otherwise
  wheel_inertia_kgm2: 7.9e-3
  brake_lag_per_s: 19.5
drive:                      # the drive motor (rig_sim/drive.py)
  stall_torque_nm: 2.8
surface:                    # the rig's own friction curve, road "rig" (paper eq. 6)
  c4: 0.41
```

Every key is checked as every config is (firmware_protocol/yamlconfig.py); an unknown
one or a bad value is one line naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from firmware_protocol.yamlconfig import ConfigError, build, load_yaml

from .drive import DriveMotor
from .friction import BurckhardtCurve, RigCurve, road_curve
from .params import PARAM_SETS, RigParams

PARAM_FILE_SUFFIXES = (".yaml", ".yml")


@dataclass(frozen=True)
class Plant:
    params: RigParams
    drive: DriveMotor = field(default_factory=DriveMotor)
    surface: RigCurve = field(default_factory=RigCurve)

    def curve(self, road: str) -> RigCurve | BurckhardtCurve:
        """A road's friction curve: the plant's own surface for the rig's road."""
        return self.surface if road == "rig" else road_curve(road)


@dataclass(frozen=True)
class ParamFile:
    base: Literal["manual", "maker"] = "maker"
    rig: dict[str, float] = field(default_factory=dict)  # read into RigParams over the base's
    drive: DriveMotor = field(default_factory=DriveMotor)
    surface: RigCurve = field(default_factory=RigCurve)


def is_param_file(name: str) -> bool:
    return name.endswith(PARAM_FILE_SUFFIXES)


def check_params(name: str) -> None:
    """ValueError in one line unless `name` is a published set or a parameter file that loads."""
    if name in PARAM_SETS:
        return
    if not is_param_file(name):
        raise ValueError(f"params={name!r} unknown, allowed: {', '.join(PARAM_SETS)} or a parameter file "
                         f"({' or '.join(PARAM_FILE_SUFFIXES)})")
    try:
        load_plant(name)
    except ConfigError as exc:
        raise ValueError(f"params: {exc}") from None


def load_plant(name: str) -> Plant:
    """The plant of a published set, or of a parameter file (read again when it changes)."""
    if name in PARAM_SETS:
        return Plant(PARAM_SETS[name])
    try:
        stamp = os.stat(name).st_mtime_ns
    except OSError:
        raise ConfigError(f"{name}: parameter file not found") from None
    return _load_file(name, stamp)


@functools.lru_cache(maxsize=64)
def _load_file(path: str, _mtime_ns: int) -> Plant:
    data = load_yaml(path)
    spec = build(ParamFile, {k: v for k, v in data.items() if k != "rig"}, path)
    base = PARAM_SETS[spec.base]
    rig = data.get("rig") or {}
    if not isinstance(rig, dict):
        raise ConfigError(f"{path}: rig: expected a mapping of RigParams fields")
    if "name" in rig:
        raise ConfigError(f"{path}: rig.name: the file's path names it; remove the key")
    params = build(RigParams, rig, path, "rig", base=base)
    for f in dataclasses.fields(RigParams):
        if f.name == "name":
            continue
        value = getattr(params, f.name)
        low_ok = value >= 0 if f.name in _MAY_BE_ZERO else value > 0
        if not low_ok:
            raise ConfigError(f"{path}: rig.{f.name}={value:g} must be {'>= 0' if f.name in _MAY_BE_ZERO else '> 0'}")
    if not params.brake_dead_zone_duty < 1.0 or not 0.0 < params.lever_angle_deg < 90.0:
        raise ConfigError(f"{path}: rig: brake_dead_zone_duty must be below 1 and lever_angle_deg in (0, 90)")
    for name in ("stall_torque_nm", "no_load_speed_radps"):
        if not getattr(spec.drive, name) > 0:
            raise ConfigError(f"{path}: drive.{name}={getattr(spec.drive, name):g} must be > 0")
    return Plant(dataclasses.replace(params, name=Path(path).stem), spec.drive, spec.surface)


# RigParams fields that a rig may have at zero (a frictionless bearing, no brake offset).
_MAY_BE_ZERO = frozenset(("wheel_viscous_nms", "road_viscous_nms", "wheel_static_nm", "road_static_nm",
                          "brake_offset_nm", "brake_dead_zone_duty"))
