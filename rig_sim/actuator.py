"""The brake actuator's command path: PWM duty -> target torque b(u).

The first-order lag c31 is a state of the physics (rig_sim.physics); this module is
what happens to a duty value before it reaches that lag on the real rig's driver.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from firmware_protocol.pwm import quantise_duty

from .params import RigParams

SIMULATION_DUTY_CLAMP = 1.0


@dataclass(frozen=True)
class BrakeActuatorConfig:
    duty_clamp: float = SIMULATION_DUTY_CLAMP
    quantise: bool = True        # 12-bit PWM register
    dead_time_ms: int = 0        # extra transport delay of the brake path, whole periods


class BrakeActuator:
    """Clamp, quantise and delay a duty command; map it through b(u)."""

    def __init__(self, params: RigParams, config: BrakeActuatorConfig = BrakeActuatorConfig()):
        if not 0.0 <= config.duty_clamp <= 1.0:
            raise ValueError(f"duty_clamp={config.duty_clamp} out of range, allowed [0, 1]")
        if config.dead_time_ms < 0:
            raise ValueError(f"dead_time_ms={config.dead_time_ms} must be >= 0")
        self._params = params
        self._config = config
        self._pipeline: deque[float] = deque([0.0] * config.dead_time_ms)
        self.applied_duty = 0.0
        # The last command and its torque: a duty held for many periods (rig-sim fit replays
        # runs of them) is mapped once. Not with a dead time: each command moves its pipeline.
        self._last: tuple[float, float] | None = None

    def command(self, duty: float) -> float:
        """Take this period's duty command; return the target torque b(u) [N m] now in force."""
        last = self._last
        if last is not None and last[0] == duty:
            return last[1]
        commanded = duty
        duty = min(max(duty, 0.0), self._config.duty_clamp)
        if self._config.quantise:
            duty = quantise_duty(duty)
        if self._pipeline:
            self._pipeline.append(duty)
            duty = self._pipeline.popleft()
        self.applied_duty = duty
        torque = self._params.brake_torque_nm(duty)
        if not self._pipeline:
            self._last = (commanded, torque)
        return torque
