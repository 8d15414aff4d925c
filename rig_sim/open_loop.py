"""Rig identification without a controller: a constant brake from a given speed."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

from firmware_protocol.files import AtomicFile

from .actuator import BrakeActuator, BrakeActuatorConfig
from .physics import RigPhysics
from .plant import load_plant

PERIOD_S = 0.001
COLUMNS = ("t_s", "wheel_omega_radps", "road_omega_radps", "brake_torque_nm", "slip",
           "brake_duty", "road_distance_m")


@dataclass(frozen=True)
class OpenLoopRun:
    params: str = "maker"
    road: str = "rig"
    omega0_radps: float = 180.0
    brake_duty: float | None = 1.0        # through the actuator model ...
    brake_torque_nm: float | None = None  # ... or a torque applied directly
    duration_s: float = 2.0
    duty_clamp: float = 1.0
    substeps: int = 1             # RK4 steps per 1 ms period (rig_sim.physics)


def simulate(run: OpenLoopRun) -> list[tuple[float, ...]]:
    """One row per millisecond, the first at t = 0 (initial state)."""
    plant = load_plant(run.params)
    params = plant.params
    direct = run.brake_torque_nm is not None
    rig = RigPhysics(params, plant.curve(run.road), plant.drive, substeps=run.substeps, direct_brake=direct)
    rig.reset(run.omega0_radps, run.omega0_radps)
    actuator = BrakeActuator(params, BrakeActuatorConfig(duty_clamp=run.duty_clamp))
    steps = round(run.duration_s / PERIOD_S)
    duty = 0.0 if run.brake_duty is None else run.brake_duty  # unused when a torque is given
    rows = [_row(0.0, rig, 0.0)]
    for k in range(1, steps + 1):
        target = run.brake_torque_nm if run.brake_torque_nm is not None else actuator.command(duty)
        rig.step(PERIOD_S, target)
        rows.append(_row(k * PERIOD_S, rig, 0.0 if direct else actuator.applied_duty))
    return rows


def _row(t_s: float, rig: RigPhysics, duty: float) -> tuple[float, ...]:
    st = rig.state
    return (t_s, st.wheel_omega_radps, st.road_omega_radps, st.brake_torque_nm, rig.slip,
            duty, rig.road_distance_m)


def write_csv(path: str | Path, rows: list[tuple[float, ...]]) -> None:
    """Written to a temporary file first, so a failed run leaves no half-written CSV."""
    with AtomicFile(path, newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(COLUMNS)
        writer.writerows([f"{v:.9g}" for v in row] for row in rows)
