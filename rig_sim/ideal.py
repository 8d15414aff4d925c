"""The ideal stop: perfect tracking of the slip reference on the plant model.

Not a physical limit: a controller that holds the slip elsewhere (above a reference below
the friction peak, say) can stop shorter, which gives a ratio under 1.

From brake start the ideal brakes at full torque (through the actuator's lag, unless the
brake is direct) until the slip first reaches its reference, then holds the slip exactly
on it, with the brake torque that keeps d(slip)/dt = 0 at every step; a later change of
the reference is met the same way (full torque or none through the lag until reached,
then the hold). Below the ABS minimum speed it brakes at full torque to a stop, as the
firmware does. Its stop distance is what a controller's is measured against
(`stop_distance_ratio`); docs/model.md gives the equations.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from firmware_protocol.contract import STANDSTILL_SPEED_RADPS

from .friction import BurckhardtCurve, RigCurve
from .params import RigParams
from .physics import RigPhysics, RigState
from .road import RoadSchedule

# slip_ref(time since brake start [s], road name, road speed [m/s]) -> reference slip
SlipReference = Callable[[float, str, float], float]
HOLD_BAND = 1e-3  # a reference that moves by more than this in one step is reached anew


@dataclass(frozen=True)
class IdealStop:
    distance_m: float   # brake start to the road wheel's stop
    time_s: float


def ideal_stop(params: RigParams, roads: RoadSchedule | RigCurve | BurckhardtCurve, initial_speed_mps: float,
               slip_ref: SlipReference, abs_min_speed_mps: float, full_torque_nm: float,
               direct_brake: bool = False, period_s: float = 0.001, max_time_s: float = 60.0) -> IdealStop:
    schedule, curve = (roads, roads.curve) if isinstance(roads, RoadSchedule) else (None, roads)
    rig = RigPhysics(params, curve)
    rig.reset(initial_speed_mps / params.wheel_radius_m, initial_speed_mps / params.road_radius_m)
    f = rig.derivatives
    r1, r2 = params.wheel_radius_m, params.road_radius_m
    holding = False
    t = 0.0
    while t < max_time_s:
        st = rig.state
        if st.road_omega_radps <= STANDSTILL_SPEED_RADPS:
            return IdealStop(rig.road_distance_m, t)
        if schedule is not None:
            schedule.update(t, rig.road_distance_m)
            rig.road = schedule.curve
        speed = rig.road_speed_mps
        if speed < abs_min_speed_mps:
            target = full_torque_nm
        else:
            ref = slip_ref(t, schedule.road if schedule is not None else "", speed)
            holding = holding and abs(rig.slip - ref) < HOLD_BAND
            if holding:
                # The torque at which the upper wheel decelerates with the road wheel at
                # constant slip, r1 dx1 = (1 - ref) r2 dx2; both sides are affine in M1.
                def gap(m1: float, st: RigState = st, ref: float = ref) -> float:  # bound now: called at once, here
                    dx1, dx2, _ = f(st.wheel_omega_radps, st.road_omega_radps, m1, rig.road.mu, m1, 0.0)
                    return r1 * dx1 - (1.0 - ref) * r2 * dx2
                g0, g1 = gap(0.0), gap(1.0)
                target = min(max(-g0 / (g1 - g0), 0.0), full_torque_nm) if g1 != g0 else st.brake_torque_nm
                st.brake_torque_nm = target
                st.wheel_omega_radps = (1.0 - ref) * r2 * st.road_omega_radps / r1  # exactly on it
            else:
                below = rig.slip < ref
                target = full_torque_nm if below else 0.0
        if direct_brake:
            st.brake_torque_nm = target
        rig.step(period_s, target)
        t += period_s
        if not holding and speed >= abs_min_speed_mps:
            holding = (rig.slip >= ref) == below  # reached it within this step
    raise ValueError(f"the ideal stop did not stop within {max_time_s:g} s")
