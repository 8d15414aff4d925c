"""Plants nobody chose, for `make bench-identify`: every parameter `rig-sim fit` fits drawn
within SPREAD of the maker set, the rest kept at the maker's, and kept to rigs the
identification programs (abs_hil/safety/programs.py) still do what they are for on:

- the brake acts within the steps' and the PRBS's duties: it starts (at its dead zone, or
  at offset / gain where that is higher) at or above the lowest step and below the PRBS's
  high level, with at least BRAKE_STEPS_ABOVE of the steps' duties above it, so the steps
  see the dead zone and the map's slope and the PRBS moves the torque, and at the highest
  step the torque is at most the tyre's at the curve's peak, so the steps hold slips over
  the brake's range instead of locking the wheel at once; the spin-up's hold duty gives at
  least HOLD_TORQUE_NM, so that its descent ends well within the run's time limit;
- a full brake locks the wheel: b(1) at least LOCK_MARGIN times the tyre's torque at the
  curve's peak, and a ramp of the brake_ramps program, from the spin-up speed, reaches its
  end slip while the road wheel is still above RAMP_LOCK_SPEED_FACTOR times the minimum
  speed (simulated), so the spin-backs show the curve past its peak and the stop gives mu of
  a locked wheel;
- the drive's no-load speed clears the spin-up speed: at full duty there, the motor's net
  torque is at least DRIVE_MARGIN times the wheels' losses, so the spin-ups end in time;
- the friction curve's first peak is a peak mu in PEAK_MU at a slip in PEAK_SLIP, below
  the programs' slip guard and the unstable side's threshold of the fit.

The dead zone is drawn within SPREAD of the maker's too, and raised to offset / gain where
it falls below: below it a dead zone has no effect (the maker's own map has no jump), so
both kinds of map are drawn. Pure: a seed gives the same plants anywhere.
"""

from __future__ import annotations

import dataclasses
import random
from dataclasses import dataclass

from abs_hil.safety.programs import GUARD_SLIP, PROGRAMS, RAMP_END_SLIP
from firmware_protocol.contract import KMH, MIN_SPEED_KMH, PERIOD_S, SPIN_UP_SPEED_KMH
from rig_sim.actuator import BrakeActuator
from rig_sim.fit import FITTED, JUMP, JUMP_INDEX, brake_jump_nm, coordinates
from rig_sim.friction import peak
from rig_sim.physics import RigPhysics
from rig_sim.plant import Plant
from rig_sim.torque_points import UNSTABLE_SLIP

SPREAD = 0.30                 # each fitted parameter within this fraction of the maker's (the issue's)
PEAK_MU = (0.30, 0.60)        # the friction curve's first peak ...
PEAK_SLIP = (0.08, 0.22)      # ... at a slip below the guard and the unstable side
BRAKE_STEPS_ABOVE = 3         # steps' duties at which the brake acts, at least
HOLD_TORQUE_NM = 0.3         # the spin-up's brake hold, at least
LOCK_MARGIN = 1.3             # b(1) over the tyre's torque at the peak
RAMP_LOCK_SPEED_FACTOR = 1.3  # a ramp locks the wheel above this many times the minimum speed
DRIVE_MARGIN = 2.0            # the motor's net torque at the spin-up speed over the wheels' losses
MAX_TRIES = 10_000            # draws per plant before giving up (a constraint that cannot be met)

assert PEAK_SLIP[1] < min(GUARD_SLIP, UNSTABLE_SLIP)


@dataclass(frozen=True)
class DrawnPlant:
    plant: Plant
    draws: int                # how many draws it took (the others broke a constraint)


def step_duties() -> tuple[float, ...]:
    """The brake steps' duties, the program's one home."""
    return PROGRAMS["brake_steps"].levels


def prbs_high() -> float:
    return max(PROGRAMS["brake_prbs"].levels)


def brake_start_duty(plant: Plant) -> float:
    """The duty at which the brake first gives torque: its dead zone, or offset / gain above it."""
    p = plant.params
    return max(p.brake_dead_zone_duty, p.brake_offset_nm / p.brake_gain_nm)


def peak_tyre_torque_nm(plant: Plant) -> float:
    """The tyre's torque on the upper wheel at the curve's peak, the normal force from the lever."""
    p = plant.params
    _, mu = peak(plant.surface)
    normal_n = p.gravity_moment_nm / (p.lever_length_m * (p.sin_phi - mu * p.cos_phi))
    return mu * normal_n * p.wheel_radius_m


def problems(plant: Plant) -> list[str]:
    """What keeps the identification programs from doing their job on this plant (none: usable)."""
    p, out = plant.params, []
    start = brake_start_duty(plant)
    above = sum(u > start for u in step_duties())
    if not min(step_duties()) <= start < prbs_high() or above < BRAKE_STEPS_ABOVE:
        out.append(f"the brake starts at duty {start:.3f}: {above} steps above it")
    hold = PROGRAMS["spin_up"].levels[0]
    if p.brake_torque_nm(hold) < HOLD_TORQUE_NM:
        out.append(f"the spin-up's hold at duty {hold:.2f} gives {p.brake_torque_nm(hold):.2f} N m of brake")
    top_nm = p.brake_torque_nm(max(step_duties()))
    if top_nm > peak_tyre_torque_nm(plant):
        out.append(f"at the highest step the brake's {top_nm:.2f} N m locks the wheel")
    slip, mu = peak(plant.surface)
    if not (PEAK_MU[0] <= mu <= PEAK_MU[1] and PEAK_SLIP[0] <= slip <= PEAK_SLIP[1]):
        out.append(f"the curve peaks at mu {mu:.3f}, slip {slip:.3f}")
    if p.brake_torque_nm(1.0) < LOCK_MARGIN * peak_tyre_torque_nm(plant):
        out.append(f"a full brake ({p.brake_torque_nm(1.0):.2f} N m) does not lock the wheel")
    road = SPIN_UP_SPEED_KMH * KMH / p.road_radius_m
    wheel = road * p.road_radius_m / p.wheel_radius_m
    losses = (p.road_viscous_nms * road + p.road_static_nm
              + (p.wheel_viscous_nms * wheel + p.wheel_static_nm) * p.road_radius_m / p.wheel_radius_m)
    net = plant.drive.torque_nm(1.0, road) - losses
    if net < (DRIVE_MARGIN - 1.0) * losses:
        out.append(f"the drive's no-load speed {plant.drive.no_load_speed_radps:.0f} rad/s barely clears the "
                   f"spin-up speed ({road:.0f} rad/s)")
    if out:
        return out  # the simulation below only for a plant that passes the rest
    locked_at = ramp_lock_speed_mps(plant)
    if locked_at < RAMP_LOCK_SPEED_FACTOR * MIN_SPEED_KMH * KMH:
        out.append(f"a ramp locks the wheel only at {locked_at:.1f} m/s" if locked_at
                   else "a ramp never locks the wheel")
    return out


def ramp_lock_speed_mps(plant: Plant) -> float:
    """The road speed at which the brake_ramps program's first ramp, from the spin-up speed,
    reaches its end slip (0: it never does before the minimum speed)."""
    spec = PROGRAMS["brake_ramps"]
    p = plant.params
    physics = RigPhysics(p, plant.surface, plant.drive)
    road = SPIN_UP_SPEED_KMH * KMH / p.road_radius_m
    physics.reset(road * p.road_radius_m / p.wheel_radius_m, road)
    actuator = BrakeActuator(p)
    k = 0
    while physics.road_speed_mps > MIN_SPEED_KMH * KMH:
        duty = min(spec.ramp_from + spec.ramp_per_s * k * PERIOD_S, 1.0)
        physics.step(PERIOD_S, actuator.command(duty))
        if physics.slip > RAMP_END_SLIP:
            return physics.road_speed_mps
        k += 1
    return 0.0


def draw(rng: random.Random, base: Plant) -> Plant:
    """One plant: every FITTED parameter uniform within SPREAD of `base`'s (the jump through
    the dead zone, which a zero jump makes undrawable as a ratio)."""
    changes: dict[str, dict[str, float]] = {"rig": {}, "drive": {}, "surface": {}}
    for prm in FITTED:
        if prm.name == JUMP:
            continue
        section = {"rig": base.params, "drive": base.drive, "surface": base.surface}[prm.section]
        changes[prm.section][prm.name] = getattr(section, prm.name) * rng.uniform(1 - SPREAD, 1 + SPREAD)
    rig = changes["rig"]
    dead_zone = base.params.brake_dead_zone_duty * rng.uniform(1 - SPREAD, 1 + SPREAD)
    rig["brake_dead_zone_duty"] = max(dead_zone, rig["brake_offset_nm"] / rig["brake_gain_nm"])
    return Plant(dataclasses.replace(base.params, name="drawn", **rig),
                 dataclasses.replace(base.drive, **changes["drive"]),
                 dataclasses.replace(base.surface, **changes["surface"]))


def draw_plants(seed: int, n: int, base: Plant) -> list[DrawnPlant]:
    """`n` usable plants from `seed`, each with how many draws it took."""
    rng = random.Random(seed)
    plants = []
    for _ in range(n):
        for tries in range(1, MAX_TRIES + 1):
            plant = draw(rng, base)
            if not problems(plant):
                plants.append(DrawnPlant(plant, tries))
                break
        else:
            raise RuntimeError(f"no usable plant in {MAX_TRIES} draws: the constraints cannot be met")
    return plants


def param_file_data(plant: Plant) -> dict:
    """The plant as a parameter file's data (rig_sim/plant.py's format), every fitted value explicit."""
    def section(obj: object, names: list[str]) -> dict[str, float]:
        return {k: float(getattr(obj, k)) for k in names}
    rig = [p.name for p in FITTED if p.section == "rig" and p.name != JUMP] + ["brake_dead_zone_duty"]
    return {"base": "maker",
            "rig": section(plant.params, rig),
            "drive": section(plant.drive, [p.name for p in FITTED if p.section == "drive"]),
            "surface": section(plant.surface, [p.name for p in FITTED if p.section == "surface"])}


def brake_at_base(data: dict) -> dict:
    """A parameter file's data with its brake (the map, the dead zone and the lag) left to its
    base's: the start of a fit that is to find the brake alone."""
    return {**data, "rig": {k: v for k, v in data.get("rig", {}).items() if not k.startswith("brake_")}}


def describe(plant: Plant, base: Plant) -> str:
    """Each drawn value as a percent of the base's, one line."""
    ratios = coordinates(plant, base)
    parts = [f"{p.name} {100 * (r - 1):+.0f}%" for i, (p, r) in enumerate(zip(FITTED, ratios, strict=True))
             if i != JUMP_INDEX]
    start = brake_start_duty(plant)
    jump_nm = brake_jump_nm(plant)
    slip, mu = peak(plant.surface)
    return (", ".join(parts) + f"; brake starts at {start:.4f} (jump {max(jump_nm, 0.0):.3f} N m), "
            f"peak mu {mu:.3f} at slip {slip:.3f}")

