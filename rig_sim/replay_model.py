"""rig-sim fit's model of a rig: the firmware's output rules and the physics, replayed at
the times a run's commands were answered (rig_sim/c/replay.c is the same in C).

Not the firmware the emulator runs (rig_sim/firmware_core.py, firmware/core/): a fit replays
commands, not ticks, and decides from the model's own speeds, with the firmware's
thresholds as speeds and STOPPED as a speed held for a time. What the fit needs of the
firmware is which outputs each state applies; docs/firmware.md says what this leaves out.
"""

from __future__ import annotations

from firmware_protocol.contract import RPM, WATCHDOG_TIMEOUT_S
from firmware_protocol.frames import BrakeCommand, FirmwareState, Request

from .actuator import BrakeActuator, BrakeActuatorConfig
from .config import EmulatorConfig
from .hardware import steps_over  # the one stepping rule, the emulator's
from .physics import RigPhysics
from .plant import Plant, load_plant

_ACTIVE = (FirmwareState.SPIN_UP, FirmwareState.BRAKING, FirmwareState.FULL_BRAKE)
# The model's STOPPED: the road wheel below this speed for this long (the firmware's rule is on
# counts, contract.Standstill; at the end of a run nothing a fit uses depends on the difference).
STOPPED_SPEED_RADPS = 0.01 * RPM
STOPPED_HOLD_S = 0.5


class _SpeedStandstill:
    def __init__(self) -> None:
        self.since_s: float | None = None

    def reset(self) -> None:
        self.since_s = None

    def update(self, t_s: float, road_omega_radps: float) -> bool:
        if road_omega_radps < STOPPED_SPEED_RADPS:
            self.since_s = t_s if self.since_s is None else self.since_s
            return t_s - self.since_s >= STOPPED_HOLD_S
        self.since_s = None
        return False


class ReplayModel:
    def __init__(self, config: EmulatorConfig, plant: Plant | None = None):
        """`plant`: in place of the config's parameter set (rig-sim fit's candidates)."""
        rig = config.rig
        self.plant = plant or load_plant(rig.params)
        self.params = self.plant.params
        self.physics = RigPhysics(self.params, self.plant.curve(rig.road), self.plant.drive, substeps=1)
        self.actuator = BrakeActuator(self.params, BrakeActuatorConfig(
            duty_clamp=rig.duty_clamp, quantise=True, dead_time_ms=rig.dead_time_ms))
        self.duty_clamp = rig.duty_clamp
        self.spin_up_radps, self.min_speed_radps, self.overspeed_radps = \
            config.thresholds.road_omegas_radps(self.params.road_radius_m)
        self.state = FirmwareState.IDLE
        self.time_s = 0.0                 # firmware clock: physics is integrated up to here
        self.last_command_s: float | None = None
        self.fault_watchdog = False
        self.fault_overspeed = False
        self.bad_frames = 0
        self.bad_frames_since_status = False
        self.commanded_brake_duty = 0.0
        self.commanded_drive_duty = 0.0
        self.brake_target_nm = 0.0
        self.applied_drive_duty = 0.0
        self._standstill = _SpeedStandstill()
        self.road = rig.road
        self._road_after = rig.road_after
        self._road_change_at_m: float | None = None   # road distance where it changes, set at BRAKING
        self._road_change_after_m = rig.road_change_after_m

    # -- time ---------------------------------------------------------------------------
    def advance_to(self, t_s: float) -> None:
        """Integrate the physics to t_s with the outputs in force, in equal steps of at most
        (hardware.steps_over), checking limits after each."""
        t0 = self.time_s
        steps, dt = steps_over(t_s - t0)
        for k in range(1, steps + 1):
            self.physics.step(dt, self.brake_target_nm, self.applied_drive_duty)
            self.time_s = t_s if k == steps else t0 + k * dt
            self._check_limits()

    def _check_limits(self) -> None:
        road = self.physics.state.road_omega_radps
        if road > self.overspeed_radps and not self.fault_overspeed:
            self.fault_overspeed = True
            self._enter_safe()
        if self.fault_overspeed and road < STOPPED_SPEED_RADPS:
            self.fault_overspeed = False  # the trip is latched until the road wheel stops
        if (self.state in _ACTIVE and self.last_command_s is not None
                and self.time_s - self.last_command_s > WATCHDOG_TIMEOUT_S):
            self.fault_watchdog = True
            self._enter_safe()
        if self.state is FirmwareState.SPIN_UP and road >= self.spin_up_radps:
            self.state = FirmwareState.BRAKING
            self.applied_drive_duty = 0.0
            if self._road_after is not None:
                self._road_change_at_m = self.physics.road_distance_m + self._road_change_after_m
        if self._road_change_at_m is not None and self.physics.road_distance_m >= self._road_change_at_m:
            self.road, self._road_change_at_m = self._road_after, None  # type: ignore[assignment]  # set with it
            self.physics.road = self.plant.curve(self.road)
        if self.state is FirmwareState.BRAKING and road < self.min_speed_radps:
            self._enter_full_brake()
        if self.state is FirmwareState.FULL_BRAKE and self._standstill.update(self.time_s, road):
            self.state = FirmwareState.STOPPED
            self._outputs_off()

    # -- commands -----------------------------------------------------------------------
    def on_command(self, cmd: BrakeCommand) -> None:
        """A usable BrakeCommand, at the current firmware time."""
        self.last_command_s = self.time_s
        req, state = cmd.request, self.state
        if req is Request.RESET:
            if state is FirmwareState.SAFE and self.fault_overspeed:
                pass  # not until the road wheel has stopped
            elif state in (FirmwareState.SAFE, FirmwareState.STOPPED) or state in _ACTIVE:
                self.state = FirmwareState.IDLE
                self.fault_watchdog = False
                self.bad_frames = 0
                self._outputs_off()
        elif req is Request.RELEASE:
            if state in _ACTIVE:
                self.state = FirmwareState.IDLE
                self._outputs_off()
        elif req is Request.SPIN_UP and state is FirmwareState.IDLE:
            self.state = FirmwareState.SPIN_UP
        elif req is Request.FULL_BRAKE and state is FirmwareState.BRAKING:
            self._enter_full_brake()
        self.commanded_brake_duty = cmd.brake_duty
        self.commanded_drive_duty = cmd.drive_duty
        self._apply_outputs()

    def on_bad_frame(self) -> None:
        self.bad_frames = min(self.bad_frames + 1, 255)
        self.bad_frames_since_status = True

    def _apply_outputs(self) -> None:
        state = self.state
        if state is FirmwareState.SPIN_UP:
            self.applied_drive_duty = self.commanded_drive_duty
            self.brake_target_nm = self.actuator.command(0.0)
        elif state is FirmwareState.BRAKING:
            self.applied_drive_duty = 0.0
            self.brake_target_nm = self.actuator.command(self.commanded_brake_duty)
        elif state is FirmwareState.FULL_BRAKE:
            self.applied_drive_duty = 0.0
            self.brake_target_nm = self.actuator.command(self.duty_clamp)
        else:
            self._outputs_off()

    def _enter_full_brake(self) -> None:
        self.state = FirmwareState.FULL_BRAKE
        self._standstill.reset()
        self._apply_outputs()

    def _enter_safe(self) -> None:
        self.state = FirmwareState.SAFE
        self._outputs_off()

    def _outputs_off(self) -> None:
        self.applied_drive_duty = 0.0
        self.brake_target_nm = self.actuator.command(0.0)

    @property
    def active(self) -> bool:
        """Spinning up or braking: the watchdog is armed."""
        return self.state in _ACTIVE
