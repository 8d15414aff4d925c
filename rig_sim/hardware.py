"""What a real rig's hardware does around its firmware core: the physics, the brake
driver's dead time and map b(u), the road change of a scenario, and the encoders.

No I/O and no rule of the firmware here: the emulator hands the core the counters this
reads and gives this the PWM outputs the core sets (rig_sim/emulator.py).
"""

from __future__ import annotations

import math
from collections import deque

from firmware_protocol.contract import PERIOD_S
from firmware_protocol.encoder import COUNTER_BITS, RAD_PER_COUNT
from firmware_protocol.frames import FirmwareState
from firmware_protocol.pwm import PWM_LEVELS

from .config import EmulatorConfig
from .physics import RigPhysics
from .plant import Plant, load_plant

_WRAP = 1 << COUNTER_BITS
# A span to integrate that is a little over a period is one step, not a period and a sliver:
# rig-sim fit replays a realtime run's commands at the times they were answered, which jitter
# about the period (99 % of the gaps under 1.34 ms here), and each sliver cost a whole RK4
# step (1.48 steps a command, against 1.00 in lockstep).
STEP_SLACK = 0.5


def steps_over(span_s: float) -> tuple[int, float]:
    """A span to integrate as (steps, step length): equal steps of at most (1 + STEP_SLACK)
    periods, nearly always one; (0, 0.0) for an empty span."""
    if span_s <= 1e-12:
        return 0, 0.0
    steps = max(1, math.ceil(span_s / PERIOD_S - STEP_SLACK))
    return steps, span_s / steps


class RigHardware:
    def __init__(self, config: EmulatorConfig, plant: Plant | None = None):
        rig = config.rig
        self.plant = plant or load_plant(rig.params)
        self.params = self.plant.params
        self.physics = RigPhysics(self.params, self.plant.curve(rig.road), self.plant.drive, substeps=1, engine="c")
        self.time_s = 0.0                 # the physics is integrated up to here
        # The brake driver's extra transport delay: the PWM it gets reaches the brake this
        # many ticks later (the firmware reports the PWM it sets, not the delayed one).
        self._dead_time: deque[int] | None = deque([0] * rig.dead_time_ms) if rig.dead_time_ms else None
        self._firmware_brake_pwm = 0
        self.brake_pwm = 0                # at the brake, after the dead time
        self.drive_pwm = 0
        self.brake_target_nm = self.params.brake_torque_nm(0.0)
        self._torque_of: dict[int, float] = {0: self.brake_target_nm}
        self.road = rig.road
        self._road_after = rig.road_after
        self._road_change_at_m: float | None = None   # road distance where it changes, set at BRAKING
        self._road_change_after_m = rig.road_change_after_m
        self._state = FirmwareState.IDLE

    @property
    def brake_duty(self) -> float:
        return self.brake_pwm / PWM_LEVELS

    @property
    def drive_duty(self) -> float:
        return self.drive_pwm / PWM_LEVELS

    def advance_to(self, t_s: float) -> None:
        """Integrate the physics to t_s with the outputs in force, in equal steps (steps_over)."""
        t0 = self.time_s
        steps, dt = steps_over(t_s - t0)
        for k in range(1, steps + 1):
            self.physics.step(dt, self.brake_target_nm, self.drive_duty)
            self.time_s = t_s if k == steps else t0 + k * dt
            if self._road_change_at_m is not None and self.physics.road_distance_m >= self._road_change_at_m:
                self.road, self._road_change_at_m = self._road_after, None  # type: ignore[assignment]  # set with it
                self.physics.road = self.plant.curve(self.road)

    def counts(self, t_s: float, wheel_extra: int = 0, road_extra: int = 0) -> tuple[int, int]:
        """Both 32-bit counters at t_s >= time_s (speed-extrapolated within the step), plus counts
        a fault adds to this sample."""
        st = self.physics.state
        dt = max(t_s - self.time_s, 0.0)
        wheel = math.floor((st.wheel_angle_rad + st.wheel_omega_radps * dt) / RAD_PER_COUNT)
        road = math.floor((st.road_angle_rad + st.road_omega_radps * dt) / RAD_PER_COUNT)
        return (wheel + wheel_extra) % _WRAP, (road + road_extra) % _WRAP

    def set_outputs(self, brake_pwm: int, drive_pwm: int, state: FirmwareState) -> None:
        """The firmware's outputs, in force from now; and its state, for the scenario's road change."""
        self.drive_pwm = drive_pwm
        self._firmware_brake_pwm = brake_pwm
        if self._dead_time is None:
            self._brake(brake_pwm)
        if state is not self._state:
            if state is FirmwareState.BRAKING and self._road_after is not None:
                self._road_change_at_m = self.physics.road_distance_m + self._road_change_after_m
            self._state = state

    def tick(self) -> None:
        """The 1 ms timer: the dead time's pipeline moves on by one."""
        if self._dead_time is not None:
            self._dead_time.append(self._firmware_brake_pwm)
            self._brake(self._dead_time.popleft())

    def _brake(self, pwm: int) -> None:
        self.brake_pwm = pwm
        torque = self._torque_of.get(pwm)
        if torque is None:
            torque = self._torque_of[pwm] = self.params.brake_torque_nm(pwm / PWM_LEVELS)
        self.brake_target_nm = torque
