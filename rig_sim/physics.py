"""The rig's equations of motion (docs/model.md; the paper's (1)-(6) plus brake lag and signs).

States: upper-wheel speed x1, road-wheel speed x2 [rad/s], brake torque M1 [N m], and
both shaft angles [rad] for the encoders. Fixed-step RK4. One step per 1 ms period is
enough: against 0.1 ms sub-steps the open-loop traces differ by less than 0.002 % of
their range at every speed, standstill included (tests/test_rig_physics.py), so the
default is one step; `substeps` stays for convergence checks.

The derivative is the hot path of the emulator (four calls per step, two steps per
period when a command splits it): the parameters are bound once as plain floats.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from .drive import DriveMotor
from .friction import BurckhardtCurve, RigCurve
from .params import RigParams

MIN_SPEED_MPS = 1e-9  # only guards the slip division at exact standstill
ENGINES = ("python", "c")


@dataclass
class RigState:
    wheel_omega_radps: float = 0.0
    road_omega_radps: float = 0.0
    brake_torque_nm: float = 0.0
    wheel_angle_rad: float = 0.0
    road_angle_rad: float = 0.0


# mu(slip, road_speed_mps), and the state's derivatives f(x1, x2, m1, mu, brake_target_nm, drive_duty).
Friction = Callable[[float, float], float]
Derivatives = Callable[[float, float, float, Friction, float, float], tuple[float, float, float]]


def rig_derivatives(params: RigParams, drive: DriveMotor, direct_brake: bool) -> Derivatives:
    """f(x1, x2, m1, mu, brake_target_nm, drive_duty) -> (dx1, dx2, dm1), docs/model.md's equations."""
    p = params
    r1, r2 = p.wheel_radius_m, p.road_radius_m
    inv_fade = 1.0 / p.friction_fade_speed_mps
    inv_eps = 1.0 / p.sign_smoothing_radps
    mg, m10, m20, d1, d2 = p.gravity_moment_nm, p.wheel_static_nm, p.road_static_nm, p.wheel_viscous_nms, \
        p.road_viscous_nms
    lever, sin_phi, cos_phi = p.lever_length_m, p.sin_phi, p.cos_phi
    inv_j1, inv_j2 = 1.0 / p.wheel_inertia_kgm2, 1.0 / p.road_inertia_kgm2
    lag = 0.0 if direct_brake else p.brake_lag_per_s
    drive_torque, sqrt, tanh = drive.torque_nm, math.sqrt, math.tanh

    def f(x1: float, x2: float, m1: float, mu: Friction, brake_target_nm: float,
          drive_duty: float) -> tuple[float, float, float]:
        v1, v2 = r1 * x1, r2 * x2
        if v2 >= v1:   # mu(0) = 0, so the switch of s is continuous
            s, slip = 1.0, (v2 - v1) / (v2 if v2 > MIN_SPEED_MPS else MIN_SPEED_MPS)
        else:
            s, slip = -1.0, (v1 - v2) / (v1 if v1 > MIN_SPEED_MPS else MIN_SPEED_MPS)
        norm = sqrt(v1 * v1 + v2 * v2) * inv_fade  # not hypot: its rounding is CPython's own (c/replay.c)
        fade = (3.0 - 2.0 * norm) * norm * norm if norm < 1.0 else 1.0
        smu = s * mu(slip * fade, v2) * fade
        s1 = tanh(x1 * inv_eps)
        fn = (mg + s1 * (m1 + m10) + d1 * x1) / (lever * (sin_phi - smu * cos_phi))
        tyre = fn * smu
        dx1 = (tyre * r1 - d1 * x1 - s1 * (m10 + m1)) * inv_j1
        drive_nm = drive_torque(drive_duty, x2) if drive_duty > 0.0 else 0.0
        dx2 = (drive_nm - tyre * r2 - d2 * x2 - tanh(x2 * inv_eps) * m20) * inv_j2
        return dx1, dx2, lag * (brake_target_nm - m1)

    return f


class RigPhysics:
    def __init__(self, params: RigParams, road: RigCurve | BurckhardtCurve,
                 drive: DriveMotor = DriveMotor(), substeps: int = 1,
                 direct_brake: bool = False, engine: str = "python"):
        """engine: "python", or "c": the step in C where it can be (rig_sim/replay_c.py's
        PhysicsSteps, the same arithmetic to the last bit; the rig's own curve, not
        direct_brake), else in Python, and `engine_used` says why."""
        if substeps < 1:
            raise ValueError(f"substeps={substeps} must be >= 1")
        if engine not in ENGINES:
            raise ValueError(f"engine={engine!r}: allowed {', '.join(ENGINES)}")
        self.params = params
        self.drive = drive
        self.substeps = substeps
        # Direct: the brake torque is what is commanded (no actuator lag), as the paper simulated.
        self.direct_brake = direct_brake
        self.engine = engine
        self.derivatives = rig_derivatives(params, drive, direct_brake)
        self.state = RigState()
        self.road = road

    @property
    def road(self) -> RigCurve | BurckhardtCurve:
        return self._road

    @road.setter
    def road(self, road: RigCurve | BurckhardtCurve) -> None:
        """The road, and the step that runs on it (a road change rebinds the C step)."""
        self._road = road
        self._c_steps = None
        self.engine_used = "Python"
        if self.engine == "c":
            if self.direct_brake:
                self.engine_used = "Python (direct_brake has no C step)"
                return
            from .replay_c import physics_steps
            self._c_steps, why = physics_steps(self.params, road, self.drive)
            self.engine_used = "C" if self._c_steps is not None else f"Python ({why})"

    def reset(self, wheel_omega_radps: float, road_omega_radps: float) -> None:
        self.state = RigState(wheel_omega_radps, road_omega_radps)

    def step(self, period_s: float, brake_target_nm: float, drive_duty: float = 0.0) -> None:
        """Advance one period with the brake target and drive duty held (zero-order hold)."""
        if self._c_steps is not None:
            self._c_steps(self.state, self.substeps, period_s / self.substeps, brake_target_nm, drive_duty)
            return
        st = self.state
        x1, x2, m1, a1, a2 = (st.wheel_omega_radps, st.road_omega_radps, st.brake_torque_nm,
                              st.wheel_angle_rad, st.road_angle_rad)
        if self.direct_brake:
            m1 = max(brake_target_nm, 0.0)
        h = period_s / self.substeps
        hh, h6 = 0.5 * h, h / 6.0
        f, mu, u, d = self.derivatives, self.road.mu, brake_target_nm, drive_duty
        for _ in range(self.substeps):
            k1 = f(x1, x2, m1, mu, u, d)
            y1, y2 = x1 + hh * k1[0], x2 + hh * k1[1]
            k2 = f(y1, y2, m1 + hh * k1[2], mu, u, d)
            z1, z2 = x1 + hh * k2[0], x2 + hh * k2[1]
            k3 = f(z1, z2, m1 + hh * k2[2], mu, u, d)
            w1, w2 = x1 + h * k3[0], x2 + h * k3[1]
            k4 = f(w1, w2, m1 + h * k3[2], mu, u, d)
            # The angles integrate the speeds at the same stages (their own RK4 rows).
            a1 += h6 * (x1 + 2.0 * (y1 + z1) + w1)
            a2 += h6 * (x2 + 2.0 * (y2 + z2) + w2)
            x1 += h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            x2 += h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
            m1 += h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
            # Brake, bearings and tyre contact only dissipate once the drive is off: a wheel
            # cannot be driven backwards, so the smoothed signs' undershoot is cut at zero.
            if x1 < 0.0:
                x1 = 0.0
            if x2 < 0.0:
                x2 = 0.0
        st.wheel_omega_radps, st.road_omega_radps, st.brake_torque_nm = x1, x2, m1
        st.wheel_angle_rad, st.road_angle_rad = a1, a2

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
        return (v2 - v1) / max(v1, v2, MIN_SPEED_MPS)

    @property
    def road_distance_m(self) -> float:
        return self.params.road_radius_m * self.state.road_angle_rad
