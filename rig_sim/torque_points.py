"""What the wheels' decelerations say about the torques on them, for `rig-sim fit`: points
of the friction curve mu(slip), and of the brake's torque.

While the drive is off, the road wheel's equation gives the tyre force's torque from its
deceleration, and the upper wheel's gives the brake's and its bearing's torques (which also
load the tyre, docs/model.md) from its own; together they give mu without the brake torque,
which is not measured:

    T = F_n mu = -(J2 x2' + d2 x2 + M20) / r2                       (road wheel)
    S = s1 (M1 + M10) + d1 x1 = T r1 - J1 x1'                       (upper wheel)
    F_n = (Mg + S) / (L (sin phi - mu cos phi))  =>  mu = T L sin phi / (Mg + S + T L cos phi)

The speeds and decelerations are a local polynomial fit (Savitzky-Golay) of the counts over
MU_SPAN_S, on a 1 ms grid of the firmware's sample times (a lost reply is interpolated over).
It is of order MU_ORDER, 4: a quadratic's deceleration is the window's mean, and through the
lock-ups and spin-backs of the ramps, where the deceleration changes within the window, that
mean biased the curve's slope c1 well beyond 2 %; order 4 over a longer window has less bias
and no more noise (docs/results.md).
These points see the curve on both sides of its peak, where the simulated residuals of
rig_sim/fit.py are not taken (a wheel past the peak locks within milliseconds).

The upper wheel's equation gives the brake's torque too, M1 = (S - d1 x1) / s1 - M10 while
it turns; against the brake map b(u) of the duties in force through the lag c31 it gives the
brake's four parameters without a simulation of the rig (an equation-error start for the
output-error fit). Only the kinematics are kept here; the torques follow from the
parameters being fitted.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from firmware_protocol.encoder import RAD_PER_COUNT
from firmware_protocol.frames import Request
from firmware_protocol.pwm import quantise_duty

from .bus_record import BusRecord
from .friction import RigCurve
from .params import RigParams

GRID_S = 1e-3
MU_SPAN_S = 0.061          # the local fit's window: 61 samples ...
MU_ORDER = 4               # ... of this order (module docstring)
MU_MIN_SPEED_MPS = 1.5     # above the model's friction fade (1 m/s), with margin for the window
BRAKE_MIN_RADPS = 10.0     # the brake's torque shows only while the wheel turns (s1 = 1)
# A gap between replies longer than this (three lost in a row, or a stall of a realtime loop)
# is a straight line on the grid, over a deceleration that is not: no point's window spans one.
MAX_GAP_S = 0.004
# Beyond the rig curve's peak (0.19; 0.21 on the recovery test's plant) the curve is unstable:
# a wheel there locks within milliseconds, so every point of that side is a transient.
UNSTABLE_SLIP = 0.25
# On the stable side a point is taken only where the slip is steady over its window (its
# spread, the standard deviation there, under this): through a transient the slip changes
# faster than the window's polynomial follows, and the curve bends, so the window's mean mu is
# not mu at its mean slip. That bias, all on the curve's rise, made a +1.5 to +3.5 % at the
# true wheels (docs/results.md). The stable side has steady points aplenty (the steps and the
# PRBS hold a slip); the unstable side has only transients, all kept.
STEADY_SLIP_SPREAD = 0.01
BRAKE_SCAN_STRIDE = 10     # the dead zone's scan: every tenth duty used, then each near the best
BRAKE_LAG_RANGE_PER_S = (1.0, 200.0)
# Points within one window share their samples, and so their errors: the fit's intervals
# take each window of points as one group (rig_sim.fit.window_covariance).
MU_GROUP = round(MU_SPAN_S / GRID_S)
COUNT_NOISE = 1.0 / math.sqrt(12.0)  # a count's floor quantisation [counts RMS]
# A point's errors in both coordinates, from the counts' quantisation through the local fit
# (white noise: only their ratio is used, which is the fit's own): the slip's from the two
# speeds, mu's from the road wheel's deceleration. On the curve's rise, where it is steep,
# the slip's error is most of a point's error in mu: weighed by the effective variance, the
# steep points no longer pull the rise to the side their slips scatter to (errors in the
# variables: a +3 to +28 % at the true wheels, docs/results.md). EV_CAP bounds how far a
# point is weighed down (5 times), or the fit could make the curve a step to weigh them all out.
EV_CAP = 25.0


@functools.lru_cache(maxsize=2)
def _savgol_gain(deriv: int) -> float:
    from scipy.signal import savgol_coeffs
    span = 2 * (MU_GROUP // 2) + 1
    return float(np.linalg.norm(savgol_coeffs(span, MU_ORDER, deriv=deriv, delta=GRID_S)))


@dataclass(frozen=True)
class CurveSamples:
    """The measured kinematics at each point: slip and both wheels' speeds [rad/s] and
    accelerations [rad/s^2]; `group`: the window of MU_GROUP samples it is in."""
    slip: np.ndarray
    wheel_radps: np.ndarray
    wheel_accel: np.ndarray
    road_radps: np.ndarray
    road_accel: np.ndarray
    group: np.ndarray

    def __len__(self) -> int:
        return len(self.slip)

    def weights(self, p: RigParams, curve: RigCurve) -> np.ndarray:
        """1 / each point's error in mu with the slip's error as the curve's slope carries it,
        relative to mu's own (the effective variance; at most EV_CAP)."""
        speed_noise = COUNT_NOISE * RAD_PER_COUNT * _savgol_gain(1)
        slip_noise = math.hypot(p.wheel_radius_m, p.road_radius_m) * speed_noise / (self.road_radps * p.road_radius_m)
        mu_noise = (p.road_inertia_kgm2 * COUNT_NOISE * RAD_PER_COUNT * _savgol_gain(2) / p.road_radius_m
                    * p.lever_length_m * p.sin_phi / p.gravity_moment_nm)
        ratio = curve.slope(self.slip) * slip_noise / mu_noise
        return 1.0 / np.sqrt(1.0 + np.minimum(ratio * ratio, EV_CAP))

    def mu(self, p: RigParams) -> np.ndarray:
        """mu at each point, from both wheels' equations with these parameters (module docstring)."""
        tyre_n = tyre_force_n(p, self.road_radps, self.road_accel)
        upper_nm = upper_wheel_nm(p, tyre_n, self.wheel_accel)
        lever = p.lever_length_m
        return tyre_n * lever * p.sin_phi / (p.gravity_moment_nm + upper_nm + tyre_n * lever * p.cos_phi)


@dataclass(frozen=True)
class Kinematics:
    """A run on the 1 ms grid: both wheels' speeds and accelerations, and the drive and
    brake duties in force."""
    wheel_radps: np.ndarray
    wheel_accel: np.ndarray
    road_radps: np.ndarray
    road_accel: np.ndarray
    drive_duty: np.ndarray
    brake_duty: np.ndarray      # as the firmware applies it: its 12-bit register, 0 unless braking
    measured: np.ndarray        # no gap of MAX_GAP_S within the sample's window

    def slip(self, params: RigParams) -> np.ndarray:
        v1, v2 = self.wheel_radps * params.wheel_radius_m, self.road_radps * params.road_radius_m
        return (v2 - v1) / np.maximum(v2, 1e-9)


def tyre_force_n(p: RigParams, road_radps: np.ndarray, road_accel: np.ndarray) -> np.ndarray:
    """F_n mu from the road wheel's equation with the drive off (module docstring)."""
    return -(p.road_inertia_kgm2 * road_accel + p.road_viscous_nms * road_radps
             + np.tanh(road_radps / p.sign_smoothing_radps) * p.road_static_nm) / p.road_radius_m


def upper_wheel_nm(p: RigParams, tyre_n: np.ndarray, wheel_accel: np.ndarray) -> np.ndarray:
    """S = s1 (M1 + M10) + d1 x1, from the upper wheel's equation (module docstring)."""
    return tyre_n * p.wheel_radius_m - p.wheel_inertia_kgm2 * wheel_accel


def kinematics(rec: BusRecord) -> Kinematics:
    from scipy.signal import savgol_filter
    t = rec.reply_t_s
    grid = np.arange(t[0], t[-1], GRID_S)
    span = 2 * (MU_GROUP // 2) + 1
    kin = []
    for counts in (rec.wheel_counts, rec.road_counts):
        angle = np.interp(grid, t, counts * RAD_PER_COUNT)
        kin += [savgol_filter(angle, span, MU_ORDER, deriv=d, delta=GRID_S) for d in (1, 2)]
    in_force = np.searchsorted(rec.command_t_s, grid, side="right") - 1
    drive = np.array([c.drive_duty for c in rec.commands])[in_force]
    brake = np.array([quantise_duty(c.brake_duty) if c.request in (Request.BRAKE, Request.FULL_BRAKE) else 0.0
                      for c in rec.commands])[in_force]
    wheel_radps, wheel_accel, road_radps, road_accel = kin
    after = np.clip(np.searchsorted(t, grid), 1, len(t) - 1)
    gap = (t[after] - t[after - 1]) > MAX_GAP_S
    spans_gap = np.convolve(gap.astype(float), np.ones(span), mode="same") > 0
    return Kinematics(wheel_radps, wheel_accel, road_radps, road_accel, drive, brake, ~spans_gap)


def curve_samples(rec: BusRecord, params: RigParams) -> CurveSamples:
    """Run `rec`'s points of the curve, one a millisecond: drive off, road speed above
    MU_MIN_SPEED_MPS, the road wheel ahead of the upper one (braking), and on the curve's
    stable side a steady slip (STEADY_SLIP_SPREAD)."""
    k = kinematics(rec)
    slip = k.slip(params)
    steady = (slip >= UNSTABLE_SLIP) | (window_spread(slip, MU_GROUP) < STEADY_SLIP_SPREAD)
    use = (k.drive_duty == 0.0) & (k.road_radps * params.road_radius_m > MU_MIN_SPEED_MPS) & (slip > 0.0) \
        & k.measured & steady
    return CurveSamples(slip[use], k.wheel_radps[use], k.wheel_accel[use], k.road_radps[use], k.road_accel[use],
                        np.flatnonzero(use) // MU_GROUP)


def window_spread(x: np.ndarray, span: int) -> np.ndarray:
    """The standard deviation of x over the `span` samples centred on each (the ends' windows
    padded with the end value)."""
    half = span // 2
    padded = np.pad(x, half, mode="edge")
    box = np.ones(2 * half + 1) / (2 * half + 1)
    mean = np.convolve(padded, box, mode="valid")
    return np.sqrt(np.maximum(np.convolve(padded ** 2, box, mode="valid") - mean ** 2, 0.0))


@dataclass(frozen=True)
class BrakeSamples:
    """A run's points of the brake torque: the grid's kinematics and duties, and the points
    (indices into the grid) where the upper wheel turns and the drive is off."""
    kin: Kinematics
    points: np.ndarray

    def measured_nm(self, p: RigParams) -> np.ndarray:
        """M1 at the points from both wheels' equations (module docstring)."""
        k, i = self.kin, self.points
        s1 = np.tanh(k.wheel_radps[i] / p.sign_smoothing_radps)
        upper = upper_wheel_nm(p, tyre_force_n(p, k.road_radps[i], k.road_accel[i]), k.wheel_accel[i])
        return (upper - p.wheel_viscous_nms * k.wheel_radps[i]) / s1 - p.wheel_static_nm

    def model_nm(self, p: RigParams) -> np.ndarray:
        """M1 at the points from the duties in force: b(u) through the lag, from rest."""
        from scipy.signal import lfilter
        duty = self.kin.brake_duty
        target = np.where(duty < p.brake_dead_zone_duty, 0.0,
                          np.maximum(p.brake_gain_nm * duty - p.brake_offset_nm, 0.0))
        alpha = math.exp(-p.brake_lag_per_s * GRID_S)
        return lfilter([0.0, 1.0 - alpha], [1.0, -alpha], target)[self.points]


def brake_samples(rec: BusRecord) -> BrakeSamples:
    k = kinematics(rec)
    turning = (k.wheel_radps > BRAKE_MIN_RADPS) & (k.drive_duty == 0.0) & k.measured
    return BrakeSamples(k, np.flatnonzero(turning))


def joined(samples: list[CurveSamples]) -> CurveSamples:
    """Several runs' points as one set, each run's groups its own."""
    groups, n = [], 0
    for s in samples:
        groups.append(s.group + n)
        n += int(s.group.max()) + 1 if len(s) else 0
    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(s, name) for s in samples])
    return CurveSamples(cat("slip"), cat("wheel_radps"), cat("wheel_accel"), cat("road_radps"), cat("road_accel"),
                        np.concatenate(groups))


def fit_brake(samples: list[BrakeSamples], p: RigParams) -> RigParams:
    """`p` with the brake map and lag that best explain the brake's torque points (equation
    error; the wheels' parameters as in `p`). Given the dead zone u0 and the lag, the torque
    is linear in gain and offset: so a scan of u0 over the duties the runs used (a jump
    from zero at u0, never below it), a scalar search of the lag, and both again."""
    from scipy.optimize import minimize_scalar
    from scipy.signal import lfilter
    measured = np.concatenate([s.measured_nm(p) for s in samples])
    duties = np.unique(np.concatenate([s.kin.brake_duty for s in samples]))
    duties = duties[duties > 0.0]

    def solve(lag: float, u0: float) -> tuple[float, np.ndarray]:
        alpha = math.exp(-lag * GRID_S)
        cols = []
        for s in samples:
            on = (s.kin.brake_duty >= u0).astype(float)
            cols.append(np.column_stack([lfilter([0.0, 1.0 - alpha], [1.0, -alpha], x)[s.points]
                                         for x in (s.kin.brake_duty * on, -on)]))
        a = np.concatenate(cols)
        x, *_ = np.linalg.lstsq(a, measured, rcond=None)
        r = a @ x - measured
        return (float(r @ r) if x[0] * u0 - x[1] >= 0.0 else math.inf), x

    def best_u0(lag: float) -> float:
        coarse = duties[::BRAKE_SCAN_STRIDE]
        i = int(np.searchsorted(duties, coarse[int(np.argmin([solve(lag, u)[0] for u in coarse]))]))
        near = duties[max(i - BRAKE_SCAN_STRIDE, 0):i + BRAKE_SCAN_STRIDE + 1]
        return float(near[int(np.argmin([solve(lag, u)[0] for u in near]))])

    lag, u0 = p.brake_lag_per_s, p.brake_dead_zone_duty
    for _ in range(2):
        u0 = best_u0(lag)
        lag = float(minimize_scalar(lambda c, u=u0: solve(c, u)[0], bounds=BRAKE_LAG_RANGE_PER_S, method="bounded",
                                    options={"xatol": 1e-3}).x)
    cost, (gain, offset) = solve(lag, u0)
    if not math.isfinite(cost):
        return p
    return dataclasses.replace(p, brake_gain_nm=float(gain), brake_offset_nm=float(offset),
                               brake_dead_zone_duty=u0, brake_lag_per_s=lag)
