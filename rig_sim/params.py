"""The rig's two published parameter sets (docs/model.md), selectable by name."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class RigParams:
    name: str
    wheel_radius_m: float          # r1, upper (braked) wheel
    road_radius_m: float           # r2, lower (road) wheel
    lever_angle_deg: float         # phi
    lever_length_m: float          # L
    wheel_inertia_kgm2: float      # J1
    road_inertia_kgm2: float       # J2
    wheel_viscous_nms: float       # d1 [kg m^2/s]
    road_viscous_nms: float        # d2
    wheel_static_nm: float         # M10
    road_static_nm: float          # M20
    gravity_moment_nm: float       # Mg
    brake_lag_per_s: float         # c31
    brake_dead_zone_duty: float    # u0
    brake_gain_nm: float = 15.24   # b(u) = gain*u - offset for u >= u0
    brake_offset_nm: float = 6.21
    # The maker's model smooths sgn(omega) as tanh(omega / this) near standstill.
    sign_smoothing_radps: float = 1.0
    # Below this wheel-speed norm friction fades out smoothly (maker's model).
    friction_fade_speed_mps: float = 1.0

    @property
    def sin_phi(self) -> float:
        return math.sin(math.radians(self.lever_angle_deg))

    @property
    def cos_phi(self) -> float:
        return math.cos(math.radians(self.lever_angle_deg))

    def brake_torque_nm(self, duty: float) -> float:
        """Static brake map b(u) of the actuator (before its lag)."""
        if duty < self.brake_dead_zone_duty:
            return 0.0
        return max(self.brake_gain_nm * duty - self.brake_offset_nm, 0.0)


MANUAL = RigParams(
    name="manual",
    wheel_radius_m=0.0995, road_radius_m=0.099,
    lever_angle_deg=65.61, lever_length_m=0.37,
    wheel_inertia_kgm2=7.53e-3, road_inertia_kgm2=25.60e-3,
    wheel_viscous_nms=1.1874e-4, road_viscous_nms=2.1468e-4,
    wheel_static_nm=0.0032, road_static_nm=0.0925,
    gravity_moment_nm=19.62,
    brake_lag_per_s=20.37, brake_dead_zone_duty=0.415,
)

MAKER = RigParams(
    name="maker",
    wheel_radius_m=0.0995, road_radius_m=0.099,
    lever_angle_deg=65.61, lever_length_m=0.37,
    wheel_inertia_kgm2=7.5281e-3, road_inertia_kgm2=25.603e-3,
    wheel_viscous_nms=1.2e-4, road_viscous_nms=2.25e-4,
    wheel_static_nm=0.003, road_static_nm=0.093,
    gravity_moment_nm=19.6181,
    brake_lag_per_s=1.0 / 0.048, brake_dead_zone_duty=6.21 / 15.24,
)

PARAM_SETS = {p.name: p for p in (MANUAL, MAKER)}


def param_set(name: str) -> RigParams:
    try:
        return PARAM_SETS[name]
    except KeyError:
        raise ValueError(f"unknown parameter set {name!r}, allowed: {', '.join(PARAM_SETS)}") from None
