"""Wheel speeds and slip from encoder counts at the 1 ms period.

At 1 ms one count is 1.5 rad/s, so a one-sample difference is too coarse for slip.
Each wheel has a steady-state Kalman filter (constant-acceleration model, white jerk,
quantisation noise): an alpha-beta-gamma tracker whose three gains are computed once
from the DARE, then run on scalars. It follows a constant deceleration without lag bias.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from firmware_protocol.encoder import COUNTER_BITS, COUNTS_PER_REV, RAD_PER_COUNT, count_delta
from firmware_protocol.yamlconfig import check_range

# The maker's calibrated rolling perimeters (docs/model.md); at equal angular speed they read
# as about 3 % slip compared with 2 pi r.
CALIBRATED_WHEEL_PERIMETER_M = 0.6004
CALIBRATED_ROAD_PERIMETER_M = 0.619


@dataclass(frozen=True)
class EstimatorConfig:
    wheel_radius_m: float = 0.0995
    road_radius_m: float = 0.099
    # 'radius': v = omega r. 'calibrated_perimeter': v = counts / 4096 * perimeter.
    distance_conversion: Literal["radius", "calibrated_perimeter"] = "radius"
    jerk_noise: float = 1.0e6          # white-jerk spectral density q [rad^2/s^5], tuned on a braking trace
    min_road_speed_mps: float = 0.5    # slip is not defined below this; reported as 0

    def __post_init__(self) -> None:
        check_range("wheel_radius_m", self.wheel_radius_m, 0.0, low_open=True)
        check_range("road_radius_m", self.road_radius_m, 0.0, low_open=True)
        check_range("jerk_noise", self.jerk_noise, 0.0, low_open=True)
        check_range("min_road_speed_mps", self.min_road_speed_mps, 0.0, low_open=True)

    def metres_per_radian(self) -> tuple[float, float]:
        if self.distance_conversion == "radius":
            return self.wheel_radius_m, self.road_radius_m
        per_rad = COUNTS_PER_REV * RAD_PER_COUNT  # = 2 pi
        return CALIBRATED_WHEEL_PERIMETER_M / per_rad, CALIBRATED_ROAD_PERIMETER_M / per_rad


def tracker_gains(period_s: float, jerk_noise: float) -> tuple[float, float, float]:
    """Steady-state Kalman gains (angle, speed, acceleration) for quantised angles."""
    t = period_s
    f = np.array([[1.0, t, t * t / 2], [0.0, 1.0, t], [0.0, 0.0, 1.0]])
    q = jerk_noise * np.array([[t**5 / 20, t**4 / 8, t**3 / 6],
                               [t**4 / 8, t**3 / 3, t**2 / 2],
                               [t**3 / 6, t**2 / 2, t]])
    r = RAD_PER_COUNT**2 / 12.0  # uniform quantisation noise of one count
    h = np.array([[1.0, 0.0, 0.0]])
    p = np.eye(3)
    for _ in range(10000):
        prior = f @ p @ f.T + q
        k = prior @ h.T / (h @ prior @ h.T + r)
        post = (np.eye(3) - k @ h) @ prior
        if np.allclose(post, p, rtol=1e-12, atol=0.0):
            break
        p = post
    return float(k[0, 0]), float(k[1, 0]), float(k[2, 0])


RESYNC_AFTER_PERIODS = 1.5


class WheelSpeedTracker:
    """Angle, speed [rad/s] and acceleration of one shaft from its wrapping counter."""

    _last_count: int | None
    _measured: float       # unwrapped angle since reset [rad]
    angle_rad: float
    omega_radps: float
    accel_radps2: float

    def __init__(self, period_s: float, gains: tuple[float, float, float], counter_bits: int = COUNTER_BITS):
        self.period_s = period_s
        self.k_angle, self.k_speed, self.k_accel = gains
        self.counter_bits = counter_bits
        self.reset()

    def update(self, count: int, dt_s: float | None = None) -> float:
        """Take a counter reading dt_s after the previous one (default: one period)."""
        if self._last_count is None:
            self._last_count = count
            return self.omega_radps
        t = self.period_s if dt_s is None else dt_s
        counts = count_delta(count, self._last_count, self.counter_bits)
        # After a gap of more than half a wrap at this speed (65 ms at 70 km/h for the 14-bit
        # counters) the shortest way round is wrong: take the reading's step nearest to the
        # advance the tracker predicts.
        wrap = 1 << self.counter_bits
        expected = (self.omega_radps * t + 0.5 * t * t * self.accel_radps2) / RAD_PER_COUNT
        counts += round((expected - counts) / wrap) * wrap
        step = counts * RAD_PER_COUNT
        self._measured += step
        self._last_count = count
        if t > RESYNC_AFTER_PERIODS * self.period_s:
            # The gains are steady-state ones for one period; after a gap of missed samples
            # they would overshoot, so restart from the mean speed over the gap.
            self.angle_rad = self._measured
            self.omega_radps = step / t
            self.accel_radps2 = 0.0
            return self.omega_radps
        # Predict over the true sample interval, then correct with the measured angle.
        angle = self.angle_rad + t * self.omega_radps + 0.5 * t * t * self.accel_radps2
        omega = self.omega_radps + t * self.accel_radps2
        residual = self._measured - angle
        self.angle_rad = angle + self.k_angle * residual
        self.omega_radps = omega + self.k_speed * residual
        self.accel_radps2 += self.k_accel * residual
        return self.omega_radps

    def speed_after(self, dt_s: float) -> float:
        """The speed dt_s after the last sample, extrapolated (for a cycle without one).

        Only ever downwards: near standstill the acceleration estimate is mostly encoder
        noise, and extrapolated upwards over a 40-cycle gap it lifted a braked road wheel's
        estimate from 0.19 to 0.68 m/s. A rise is taken from samples only, and the rig's
        wheels never turn backwards.
        """
        return max(self.omega_radps + dt_s * min(self.accel_radps2, 0.0), 0.0)

    def reset(self, omega_radps: float = 0.0) -> None:
        """Forget the counter history; start from a known speed (e.g. both wheels at rest)."""
        self._last_count = None
        self._measured = 0.0
        self.angle_rad = 0.0
        self.omega_radps = omega_radps
        self.accel_radps2 = 0.0


class SlipEstimator:
    """Road speed, wheel speed and slip from the two encoder counters."""

    def __init__(self, config: EstimatorConfig, period_s: float, counter_bits: int = COUNTER_BITS):
        self.config = config
        gains = tracker_gains(period_s, config.jerk_noise)
        self.wheel = WheelSpeedTracker(period_s, gains, counter_bits)
        self.road = WheelSpeedTracker(period_s, gains, counter_bits)
        self._m_per_rad_wheel, self._m_per_rad_road = config.metres_per_radian()
        self.wheel_speed_mps = 0.0
        self.road_speed_mps = 0.0
        self.slip = 0.0

    def reset(self, wheel_omega_radps: float = 0.0, road_omega_radps: float = 0.0) -> None:
        self.wheel.reset(wheel_omega_radps)
        self.road.reset(road_omega_radps)

    def update(self, wheel_count: int, road_count: int, dt_s: float | None = None) -> float:
        """Take one sample of both counters, dt_s after the previous; return the slip estimate."""
        self.wheel.update(wheel_count, dt_s)
        self.road.update(road_count, dt_s)
        return self._refresh(max(self.wheel.omega_radps, 0.0), max(self.road.omega_radps, 0.0))

    def coast(self, dt_s: float) -> float:
        """No sample this cycle: speeds extrapolated dt_s past the last sample."""
        return self._refresh(self.wheel.speed_after(dt_s), self.road.speed_after(dt_s))

    @property
    def slip_rate_per_s(self) -> float:
        """d(slip)/dt from both trackers' speeds and accelerations (0 where slip is not defined).

        Smoother than differencing the slip estimate: the accelerations are the Kalman
        filters' own states, not a difference of two quantised samples.
        """
        v2 = self.road_speed_mps
        if v2 < self.config.min_road_speed_mps:
            return 0.0
        a1 = self.wheel.accel_radps2 * self._m_per_rad_wheel
        a2 = self.road.accel_radps2 * self._m_per_rad_road
        return (self.wheel_speed_mps * a2 - v2 * a1) / (v2 * v2)

    def _refresh(self, wheel_omega_radps: float, road_omega_radps: float) -> float:
        self.wheel_speed_mps = wheel_omega_radps * self._m_per_rad_wheel
        self.road_speed_mps = road_omega_radps * self._m_per_rad_road
        self.slip = slip_from_speeds(self.road_speed_mps, self.wheel_speed_mps,
                                     self.config.min_road_speed_mps)
        return self.slip


def slip_from_speeds(road_speed_mps: float, wheel_speed_mps: float, min_road_speed_mps: float) -> float:
    """Braking slip, eq. (5), clamped to [-1, 1]; 0 where the road speed is too low to tell."""
    if road_speed_mps < min_road_speed_mps:
        return 0.0
    slip = (road_speed_mps - wheel_speed_mps) / road_speed_mps
    return min(max(slip, -1.0), 1.0)
