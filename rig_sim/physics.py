"""The rig's equations of motion (RIG.md; the paper's (1)-(6) plus brake lag and signs).

States: upper-wheel speed x1, road-wheel speed x2 [rad/s], brake torque M1 [N m], and
both shaft angles [rad] for the encoders. Fixed-step RK4 with sub-steps: the slip
dynamics are stiff at low speed, so one 1 ms period is split (default 10 x 0.1 ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .drive import DriveMotor
from .friction import RigCurve, BurckhardtCurve
from .params import RigParams

_MIN_SPEED_MPS = 1e-9  # only guards the slip division at exact standstill


@dataclass
class RigState:
    wheel_omega_radps: float = 0.0
    road_omega_radps: float = 0.0
    brake_torque_nm: float = 0.0
    wheel_angle_rad: float = 0.0
    road_angle_rad: float = 0.0


class RigPhysics:
    def __init__(self, params: RigParams, road: RigCurve | BurckhardtCurve,
                 drive: DriveMotor = DriveMotor(), substeps: int = 10,
                 direct_brake: bool = False):
        if substeps < 1:
            raise ValueError(f"substeps={substeps} must be >= 1")
        self.params = params
        self.road = road
        self.drive = drive
        self.substeps = substeps
        # Direct: the brake torque is what is commanded (no actuator lag), as the paper simulated.
        self.direct_brake = direct_brake
        self.state = RigState()
        self.drive_torque_nm = 0.0

    def reset(self, wheel_omega_radps: float, road_omega_radps: float) -> None:
        self.state = RigState(wheel_omega_radps, road_omega_radps)

    def step(self, period_s: float, brake_target_nm: float, drive_duty: float = 0.0) -> None:
        """Advance one period with the brake target and drive duty held (zero-order hold)."""
        st = self.state
        x1, x2, m1, a1, a2 = (st.wheel_omega_radps, st.road_omega_radps, st.brake_torque_nm,
                              st.wheel_angle_rad, st.road_angle_rad)
        if self.direct_brake:
            m1 = max(brake_target_nm, 0.0)
        h = period_s / self.substeps
        f = self._derivatives
        for _ in range(self.substeps):
            k1 = f(x1, x2, m1, brake_target_nm, drive_duty)
            k2 = f(x1 + 0.5 * h * k1[0], x2 + 0.5 * h * k1[1], m1 + 0.5 * h * k1[2], brake_target_nm, drive_duty)
            k3 = f(x1 + 0.5 * h * k2[0], x2 + 0.5 * h * k2[1], m1 + 0.5 * h * k2[2], brake_target_nm, drive_duty)
            k4 = f(x1 + h * k3[0], x2 + h * k3[1], m1 + h * k3[2], brake_target_nm, drive_duty)
            h6 = h / 6.0
            a1 += h6 * (x1 + 2.0 * (x1 + 0.5 * h * k1[0]) + 2.0 * (x1 + 0.5 * h * k2[0]) + x1 + h * k3[0])
            a2 += h6 * (x2 + 2.0 * (x2 + 0.5 * h * k1[1]) + 2.0 * (x2 + 0.5 * h * k2[1]) + x2 + h * k3[1])
            x1 += h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            x2 += h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
            m1 += h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
            # Brake, bearings and tyre contact only dissipate once the drive is off: a wheel
            # cannot be driven backwards, so the smoothed signs' undershoot is cut at zero.
            x1 = max(x1, 0.0)
            x2 = max(x2, 0.0)
        st.wheel_omega_radps, st.road_omega_radps, st.brake_torque_nm = x1, x2, m1
        st.wheel_angle_rad, st.road_angle_rad = a1, a2
        self.drive_torque_nm = self.drive.torque_nm(drive_duty, x2)

    def _derivatives(self, x1: float, x2: float, m1: float, brake_target_nm: float,
                     drive_duty: float) -> tuple[float, float, float]:
        p = self.params
        r1, r2 = p.wheel_radius_m, p.road_radius_m
        v1, v2 = r1 * x1, r2 * x2
        slip = abs(v2 - v1) / max(v1, v2, _MIN_SPEED_MPS)
        s = 1.0 if v2 >= v1 else -1.0   # mu(0) = 0, so the switch is continuous
        norm = math.hypot(v1, v2) / p.friction_fade_speed_mps
        fade = (3.0 - 2.0 * norm) * norm * norm if norm < 1.0 else 1.0
        mu = self.road.mu(slip * fade, v2) * fade
        eps = p.sign_smoothing_radps
        s1, s2 = math.tanh(x1 / eps), math.tanh(x2 / eps)
        fn = (p.gravity_moment_nm + s1 * m1 + s1 * p.wheel_static_nm + p.wheel_viscous_nms * x1) / (
            p.lever_length_m * (p.sin_phi - s * mu * p.cos_phi))
        tyre = fn * s * mu
        dx1 = (tyre * r1 - p.wheel_viscous_nms * x1 - s1 * p.wheel_static_nm - s1 * m1) / p.wheel_inertia_kgm2
        dx2 = (-tyre * r2 - p.road_viscous_nms * x2 - s2 * p.road_static_nm
               + self.drive.torque_nm(drive_duty, x2)) / p.road_inertia_kgm2
        dm1 = 0.0 if self.direct_brake else p.brake_lag_per_s * (brake_target_nm - m1)
        return dx1, dx2, dm1

    @property
    def road_speed_mps(self) -> float:
        return self.params.road_radius_m * self.state.road_omega_radps

    @property
    def wheel_speed_mps(self) -> float:
        return self.params.wheel_radius_m * self.state.wheel_omega_radps

    @property
    def slip(self) -> float:
        """True slip: positive while braking (road faster), negative while driving, eq. (5)."""
        v1, v2 = self.wheel_speed_mps, self.road_speed_mps
        return (v2 - v1) / max(v1, v2, _MIN_SPEED_MPS)

    @property
    def road_distance_m(self) -> float:
        return self.params.road_radius_m * self.state.road_angle_rad
