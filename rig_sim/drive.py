"""The drive motor that spins the road wheel up (the rig's large flat DC motor).

Its model is not published. A DC motor on PWM with a freewheeling bridge:
torque = stall * (duty - omega / omega_no_load), never negative (no regeneration).
Defaults: no-load speed 260 rad/s at full duty (just above the 2344 rpm = 245 rad/s
trip, so an unattended drive does reach the trip) and 3.0 N m stall torque, which spin
the road wheel with the upper wheel in contact (about 0.033 kg m^2 total) from rest to
70 km/h (196 rad/s) in about 4 s, as the rig does in a few seconds.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DriveMotor:
    stall_torque_nm: float = 3.0
    no_load_speed_radps: float = 260.0

    def torque_nm(self, duty: float, road_omega_radps: float) -> float:
        if duty <= 0.0:
            return 0.0
        return max(self.stall_torque_nm * (min(duty, 1.0) - road_omega_radps / self.no_load_speed_radps), 0.0)
