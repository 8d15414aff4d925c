"""A fitted plant against the plant it was fitted to: each fitted parameter's error, whether
it is within the tolerance of `make bench-identify`, and whether the fit's printed 95 %
interval holds the truth. The truth is read only here, to score a fit.

Tolerances (the issue's goals): each parameter within REL_TOL of the truth, but the brake
map's jump, which may be zero (a relative error of a zero jump means nothing): there the
map itself is scored at its dead zone, in duty: the fitted map starts (gives torque) within
DEAD_ZONE_TOL_STEPS PWM steps of the true one, and the torque it jumps to there is within
the torque of that many steps of the true map's jump.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_protocol.pwm import PWM_LEVELS
from rig_sim.fit import FITTED, JUMP_INDEX, values
from rig_sim.plant import Plant

from .random_plants import brake_start_duty

REL_TOL = 0.02
DEAD_ZONE_TOL_STEPS = 1.0
PWM_STEP = 1.0 / PWM_LEVELS
BRAKE_START = "brake_start_duty"  # the scored form of the jump: where the map first gives torque


@dataclass(frozen=True)
class ParamScore:
    name: str
    error: float          # relative (fraction of the truth); the jump's in N m, the start's in PWM steps
    tolerance: float      # in the same unit
    covered: bool | None  # the printed interval holds the truth (None: no interval printed)

    @property
    def within(self) -> bool:
        return bool(abs(self.error) <= self.tolerance)  # a plain bool: the bench's JSON has it


@dataclass(frozen=True)
class Score:
    params: tuple[ParamScore, ...]

    def misses(self) -> list[str]:
        """The parameters outside their tolerance, each with its error."""
        return [f"{p.name} {p.error:+.4g}" for p in self.params if not p.within]


def score(fitted: Plant, truth: Plant, ci: dict[str, float] | None = None) -> Score:
    """Each FITTED parameter's error (the jump as the map's start and jump); `ci`: the fit's
    95 % half-widths by name (relative, the jump's in N m), to say whether each holds the truth."""
    f, t = values(fitted), values(truth)
    out = []
    for i, (p, fv, tv) in enumerate(zip(FITTED, f, t, strict=True)):
        half = None if ci is None else ci.get(p.name)
        if i == JUMP_INDEX:
            step_nm = truth.params.brake_gain_nm * PWM_STEP
            out.append(ParamScore(p.name, float(fv - tv), float(DEAD_ZONE_TOL_STEPS * step_nm),
                                  None if half is None else bool(abs(fv - tv) <= half)))
            continue
        error = float(fv / tv - 1.0)
        out.append(ParamScore(p.name, error, REL_TOL,
                              None if half is None else bool(abs(fv - tv) <= half * abs(fv))))
    start_error = float((brake_start_duty(fitted) - brake_start_duty(truth)) / PWM_STEP)
    out.append(ParamScore(BRAKE_START, start_error, DEAD_ZONE_TOL_STEPS, None))
    return Score(tuple(out))
