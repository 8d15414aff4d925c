"""Brake torque -> PWM duty through the inverse of the actuator's static map b(u)."""

from __future__ import annotations

from dataclasses import dataclass

from firmware_protocol.yamlconfig import check_range


@dataclass(frozen=True)
class BrakeMap:
    """b(u) = gain u - offset for u >= dead_zone_duty, else 0 (docs/model.md, manual values)."""

    gain_nm: float = 15.24
    offset_nm: float = 6.21
    dead_zone_duty: float = 0.415
    duty_clamp: float = 1.0   # 0.7 on the real rig

    def __post_init__(self) -> None:
        check_range("gain_nm", self.gain_nm, 0.0, low_open=True)
        check_range("dead_zone_duty", self.dead_zone_duty, 0.0, 1.0)
        check_range("duty_clamp", self.duty_clamp, 0.0, 1.0)

    @property
    def max_torque_nm(self) -> float:
        return self.torque_nm(self.duty_clamp)

    def torque_nm(self, duty: float) -> float:
        if duty < self.dead_zone_duty:
            return 0.0
        return max(self.gain_nm * duty - self.offset_nm, 0.0)

    def duty(self, torque_nm: float) -> float:
        """The duty whose b(u) is closest to `torque_nm` within [0, duty_clamp]."""
        if torque_nm <= 0.0:
            return 0.0
        duty = max((torque_nm + self.offset_nm) / self.gain_nm, self.dead_zone_duty)
        return min(duty, self.duty_clamp)
