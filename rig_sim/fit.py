"""`rig-sim fit`: the rig model fitted to what an identification's runs received on the bus.

Each run (rig_sim/bus_record.py) is re-run through the emulator's own firmware and
physics (ReplayModel, RigPhysics) with candidate parameters: its BrakeCommands applied at
the firmware times they were answered at, the encoders sampled there. The residuals are
the model's unquantised wheel angles against the encoder counts received, both wheels,
taken over windows of WINDOW_S from each window's first sample, every DECIMATE-th reply.
Each window starts from the wheel speeds measured there (multiple shooting), so that a
speed error early in a run does not weigh for the rest of it. The counts'
floor quantisation is modelled by its mean (half a count) and the CAN delay by the
SampleTime the firmware stamps; neither is differentiated through.

Besides the runs, the torques that the wheels' decelerations give (rig_sim/torque_points.py):
points of the friction curve, which fit it, and of the brake's torque, which start it.

The parameters of FITTED (docs/model.md, "Identifying your rig", says why each is
identifiable and why the others stay fixed) are fitted in the coordinates `coordinates()`
gives (ratios to the start set, the brake's jump in N m), by a Levenberg-Marquardt of our
own (levenberg_marquardt) with a finite-difference Jacobian whose columns are computed in
parallel, in the stages fit() lists, the last from several starts; the jump, which no
gradient sees, by a scan of the duties used (scan_dead_zone). The runs are replayed in C
(rig_sim/replay_c.py; the Python firmware and physics where no compiler is). The confidence
intervals come from the best start's Jacobian, as a sandwich over windows
(window_covariance), at least INTERVAL_FLOORS (REALTIME_INTERVAL_FLOORS where a run was
recorded in realtime), and as wide as the starts that end as low
disagree; the fit in percent is MATLAB compare's normalised RMSE, on wheel and road speed,
of a held-out run.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import multiprocessing
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from firmware_protocol.contract import KMH
from firmware_protocol.encoder import RAD_PER_COUNT
from firmware_protocol.frames import Request

from . import replay_c
from .bus_record import BusRecord
from .config import EmulatorConfig, ThresholdConfig
from .friction import RigCurve, peak
from .plant import Plant
from .replay_model import ReplayModel
from .torque_points import COUNT_NOISE, UNSTABLE_SLIP, brake_samples, curve_samples, fit_brake, joined

WINDOW_S = 0.5
DECIMATE = 5
DIFF_STEP = 2e-3        # relative step of the Jacobian's differences
BOUNDS = (0.2, 5.0)     # each parameter within this ratio of its start value ...
JUMP_BOUNDS_NM = (0.0, 2.5)  # ... the brake's jump, which may be zero, in N m
# The jump moves the dead zone by jump / gain: 0.005 N m is about 1.4 steps of the 12-bit
# PWM duty (2.4e-4 each), which the commanded duties must cross to show any effect.
JUMP_DIFF_STEP_NM = 0.005
MAX_CI = 0.10           # a fitted parameter's 95 % interval must be within 10 % of its value
RESET_SPAN = 20         # replies each side of the difference that tells where a window may start
LOCKED_SLIP = 0.95      # beyond UNSTABLE_SLIP and short of a locked wheel, no residual is taken
SLIP_RATE_PER_S = 2.0   # ... nor where the slip changes faster than this (a lock-up or a spin-back)
SWITCH_MARGIN_S = 0.03  # ... nor this close to the firmware's switch at a speed threshold
SPIN_UP_BAND_MPS = 0.5  # the road speed's peak within this of the spin-up speed is where the drive went off
SMOOTH_RADPS = 0.5      # a window starts only where the two differences agree within this ...
MOVING_RADPS = 2.0      # ... and both wheels turn faster than this
SPEED_SPAN = 10         # replies each side of the central difference that gives speeds (20 ms)
START_SPANS = (20, 50, 100, 200)  # replies each side of a start's quadratic: the longest the counts allow
START_SLACK = 1.25      # a longer span is taken while its residual stays within this of the shortest's
# The stages before the last to 1e-4 of their cost, the last to 1e-6 (make bench-identify;
# docs/results.md).
STAGE_TOL = 1e-4
FINAL_TOL = 1e-6
FINAL_STARTS = 4            # the whole fit from the stages' values and from three more starts (_starts_from)
START_SPREAD = 0.15         # the last moves each parameter by up to this ratio of its value ...
START_JUMP_SPREAD_NM = 0.1  # ... the jump by up to this
START_SEED = 36             # fixed: a fit of the same runs is the same fit
# A start that ends this much above the best RMS ended in a local minimum. Measured on the
# benches of 2026-12-22 (30 fits, 120 starts): starts in the result's valley ended within
# 0.18 % of its RMS (most within 0.01 %); the nearest other minima 0.84-1.55 % above it, which
# 2 % took for as low, and so refused three good fits on their values.
START_COST_SLACK = 0.004
# While the wheels roll together the runs see only r2² d1 / r1 + r1 d2, their viscous
# frictions' sum at the tyre; each one alone only in the last metre a second of the
# coast-down and in the upper wheel's 1 % share of the torque while braking. So their split
# is weakly pinned (docs/model.md): two of the starts move it (their sum kept), and where as
# good a start puts one elsewhere, that is its interval.
WEAK = ("wheel_viscous_nms", "road_viscous_nms")
WEAK_SPLIT = (0.7, 1.4)     # the upper wheel's viscous friction times these, the sum kept
DEAD_ZONE_SCAN = 0.03       # the dead zone is looked for within this duty of where it stands ...
DEAD_ZONE_STRIDE = 8        # ... at every eighth duty used, then at each near the best
DEAD_ZONE_COST_SLACK = 1e-4  # its interval: the dead zones whose cost is within this of the best's
FLOOR_SPAN = 21  # replies of the local quadratic whose residual is the counts' noise
LM_DAMPING = (1e-3, 1e-10, 1e8)  # Marquardt's lambda: first, least, most (relative to diag(JᵀJ))
LM_STEP_TOL = 1e-4       # converged too when an accepted step moves no parameter by this of itself ...
LM_STEP_FLOOR = 1e-2     # ... (a coordinate near zero, the jump's, against this)


# The brake's jump is fitted in N m, not as a ratio: a map without one (the maker's) has 0.
JUMP = "brake_jump_nm"


@dataclass(frozen=True)
class Param:
    section: str        # rig, drive or surface: the parameter file's section (rig_sim/plant.py)
    name: str
    why: str            # the experiment that identifies it (docs/model.md)


FITTED = (
    Param("rig", "wheel_inertia_kgm2", "coast_down: the wheels' deceleration ratio once the tyre lets go"),
    Param("rig", "wheel_viscous_nms", "coast_down: the speed-proportional part of the deceleration"),
    Param("rig", "road_viscous_nms", "coast_down, spin_up"),
    Param("rig", "wheel_static_nm", "coast_down: the upper wheel's own run-out at low speed"),
    Param("rig", "road_static_nm", "coast_down: the constant part of the deceleration"),
    Param("rig", "brake_gain_nm", "brake_steps: the wheel's deceleration against the duty"),
    Param("rig", "brake_offset_nm", "brake_steps"),
    # Fitted as the torque the brake jumps to at its dead zone (the dead zone follows from it,
    # gain and offset): a dead zone below offset / gain has no effect, and no gradient.
    Param("rig", JUMP, "brake_steps, brake_ramps: the torque at the duty where the brake first acts"),
    Param("rig", "brake_lag_per_s", "brake_prbs: the delay of the deceleration after each duty step"),
    Param("drive", "stall_torque_nm", "spin_up: the acceleration at each duty"),
    Param("drive", "no_load_speed_radps", "spin_up: how the acceleration falls with speed"),
    Param("surface", "c1", "full brakes: mu of the locked wheel, slip 1"),
    Param("surface", "c4", "brake_ramps: the peak's height"),
    Param("surface", "a", "brake_ramps: the peak's slip"),
    Param("surface", "p", "brake_ramps: the rise to the peak"),
)
JUMP_INDEX = next(i for i, p in enumerate(FITTED) if p.name == JUMP)


def plant_with(base: Plant, coords: Sequence[float] | np.ndarray) -> Plant:
    """`base` with the FITTED parameters at these coordinates (coordinates()): each its
    ratio to `base`'s value, the jump in N m."""
    changes: dict[str, dict[str, Any]] = {"rig": {}, "drive": {}, "surface": {}}
    # Plain floats: numpy's scalars would make every operation of the physics' hot path
    # twice as slow (0.47 s against 0.20 s for one run of the PRBS).
    for i, (p, v, c) in enumerate(zip(FITTED, values(base).tolist(), coords, strict=True)):
        changes[p.section][p.name] = float(c) if i == JUMP_INDEX else v * float(c)
    rig = changes["rig"]
    jump = rig.pop(JUMP)
    gain, offset = rig.get("brake_gain_nm", base.params.brake_gain_nm), rig.get("brake_offset_nm",
                                                                                 base.params.brake_offset_nm)
    rig["brake_dead_zone_duty"] = (offset + jump) / gain
    return Plant(dataclasses.replace(base.params, **rig), dataclasses.replace(base.drive, **changes["drive"]),
                 dataclasses.replace(base.surface, **changes["surface"]))


def values(plant: Plant) -> np.ndarray:
    """The FITTED parameters' values, in their own units."""
    return np.array([brake_jump_nm(plant) if p.name == JUMP else getattr(_section(plant, p.section), p.name)
                     for p in FITTED])


def coordinates(plant: Plant, base: Plant) -> np.ndarray:
    """The fit's coordinates of `plant`: each FITTED parameter's ratio to `base`'s, the
    jump in N m (a ratio to a jump of zero has none)."""
    v, b = values(plant), values(base)
    out = np.divide(v, b, out=np.zeros_like(v), where=b != 0.0)
    out[JUMP_INDEX] = v[JUMP_INDEX]
    return out


def brake_jump_nm(plant: Plant) -> float:
    """The torque the brake map jumps to at its dead zone (0 where the dead zone is at or
    below offset / gain, the maker's: there it has no effect)."""
    p = plant.params
    return max(p.brake_gain_nm * p.brake_dead_zone_duty - p.brake_offset_nm, 0.0)


def _section(plant: Plant, section: str) -> object:
    return {"rig": plant.params, "drive": plant.drive, "surface": plant.surface}[section]


def simulate(plant: Plant, rec: BusRecord, resets: Starts | None = None,
             until: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The model's wheel and road angles [counts] at each reply, from the first reply's.

    `resets`: the replies at which both wheels' speeds are set to the measured ones
    (starts) before going on: each window between two resets is then a run of
    its own from the rig's state, as multiple shooting has it. The brake's torque, a state
    of the commands alone, and the firmware's state go on across them. `until`: the last
    reply wanted (default all).
    """
    fw = ReplayModel(EmulatorConfig(thresholds=ThresholdConfig(rec.spin_up_speed_kmh, rec.min_speed_kmh)), plant)
    last = len(rec.reply_index) - 1 if until is None else until
    reset_at = dict(zip(resets.index.tolist(), zip(resets.wheel_radps.tolist(), resets.road_radps.tolist(),
                                                   strict=True), strict=True)) if resets is not None else {}
    bound = replay_c.bind(fw)
    if bound is not None:
        got = replay_c.replay(bound, _command_arrays(rec), rec.reply_index[:last + 1], reset_at)
        if got is not None:
            w, r = got[0] / RAD_PER_COUNT, got[1] / RAD_PER_COUNT
            return w - w[0], r - r[0]
    answered = iter(rec.reply_index[:last + 1].tolist())
    nxt = next(answered)
    j = 0
    wheel, road = [], []
    advance, on_command, state = fw.advance_to, fw.on_command, fw.physics
    for i, (t, cmd) in enumerate(zip(rec.command_t_s.tolist(), rec.commands, strict=True)):
        advance(t)
        if i == nxt:
            st = state.state
            if j in reset_at:
                st.wheel_omega_radps, st.road_omega_radps = reset_at[j]
            wheel.append(st.wheel_angle_rad)
            road.append(st.road_angle_rad)
            nxt = next(answered, -1)
            j += 1
            if nxt < 0:
                break
        on_command(cmd)
    w, r = np.array(wheel) / RAD_PER_COUNT, np.array(road) / RAD_PER_COUNT
    return w - w[0], r - r[0]


_ARRAYS: dict[int, tuple[BusRecord, replay_c.CommandArrays]] = {}  # by the record's id; it is kept with them


def _command_arrays(rec: BusRecord) -> replay_c.CommandArrays:
    held = _ARRAYS.get(id(rec))
    if held is None or held[0] is not rec:
        held = _ARRAYS[id(rec)] = (rec, replay_c.CommandArrays(rec.command_t_s, rec.commands))
    return held[1]


def measured_speeds(rec: BusRecord, span: int = RESET_SPAN) -> tuple[np.ndarray, np.ndarray]:
    """Both wheels' speeds [rad/s] at each reply, by a central difference of the counts over
    `span` replies each side (one-sided at the ends); exact for a constant deceleration."""
    t = rec.reply_t_s
    idx = np.arange(len(t))
    hi, lo = np.minimum(idx + span, len(t) - 1), np.maximum(idx - span, 0)
    wheel, road = (_rate(c[hi] - c[lo], t[hi] - t[lo]) for c in (rec.wheel_counts, rec.road_counts))
    return wheel, road


def _rate(delta_counts: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
    """Speeds [rad/s] from counts turned in each interval; 0 where an interval is empty: the
    replies at both ends share one sample time (a realtime run's first commands, queued
    before the rig listened, are answered at once, at rest)."""
    return np.divide(delta_counts * RAD_PER_COUNT, dt_s, out=np.zeros(len(dt_s)), where=dt_s > 0)


@dataclass(frozen=True)
class Starts:
    """The rig's state at each window's first reply, from the counts around it."""
    index: np.ndarray           # the replies (indices into the run's replies)
    wheel_counts: np.ndarray    # the counts there, less their noise
    road_counts: np.ndarray
    wheel_radps: np.ndarray
    road_radps: np.ndarray


def starts(rec: BusRecord, index: np.ndarray) -> Starts:
    """Each wheel's count and speed at these replies (a window's start), from a quadratic in
    time fitted to the counts around each, over the longest of START_SPANS whose RMS
    residual stays within START_SLACK of the shortest's (or of COUNT_NOISE): as long as the
    deceleration is smooth there. A start's speed error grows into its window's residuals
    over the whole window, the coast-down's last one 11 s long: a difference of two counts
    has the noise of both ends; a quadratic is exact for a constant deceleration and over
    many counts averages their noise out. The count itself, less its noise, anchors the
    window's angles."""
    t = rec.reply_t_s
    differences: tuple[np.ndarray, np.ndarray] | None = None  # the fallback's, computed if one is needed
    out = np.zeros((4, len(index)))
    for k, i in enumerate(index.tolist()):
        for m, counts in enumerate((rec.wheel_counts, rec.road_counts)):
            best, floor = None, None
            for span in START_SPANS:
                lo, hi = max(i - span, 0), min(i + span + 1, len(t))
                dt, c = t[lo:hi] - t[i], counts[lo:hi] - counts[i]
                if len(np.unique(dt)) < 3:
                    continue  # replies answered at once (a realtime run's first): no quadratic in time
                coef, res, *_ = np.polyfit(dt, c, 2, full=True)
                rms = math.sqrt(float(res[0]) / len(dt)) if len(res) else 0.0
                floor = max(rms, COUNT_NOISE) if floor is None else floor
                if rms > START_SLACK * floor:
                    break
                best = coef
            if best is None:
                differences = differences or measured_speeds(rec)
                out[m, k], out[m + 2, k] = counts[i], differences[m][i]
            else:
                out[m, k] = counts[i] + best[2]
                out[m + 2, k] = best[1] * RAD_PER_COUNT
    return Starts(index, out[0], out[1], out[2], out[3])


def smooth_replies(rec: BusRecord) -> np.ndarray:
    """Replies where a window may start: both wheels turning, their speeds the same over
    RESET_SPAN and a quarter of it (not in a lock-up or a spin-back, which the difference
    would miss)."""
    long, short = measured_speeds(rec), measured_speeds(rec, RESET_SPAN // 4)
    agree = (np.abs(long[0] - short[0]) < SMOOTH_RADPS) & (np.abs(long[1] - short[1]) < SMOOTH_RADPS)
    # Not near standstill either: the firmware's STOPPED waits for the road wheel below
    # 0.001 rad/s, which a difference of counts cannot tell from a slow turn.
    return agree & (long[0] > MOVING_RADPS) & (long[1] > MOVING_RADPS)


class Residuals:
    """The residual vector of a set of runs, as a function of the coordinates (coordinates())
    of the parameters `fitted` (indices into FITTED; the others stay at `start`'s). One part
    per run: the simulated angles against the counts. `brake_off`: only the replies before
    the run's first brake command (each run simulated only as far as that), for the stage
    that fits all but the brake. Each window's residuals, of each wheel, are taken less the
    straight line in time that fits them best (an offset and a slope): what the start's
    count and speed, estimated from the counts, may be off by, which would otherwise grow
    through the window whatever the parameters (variable projection, as if each window's
    start were fitted too). What is left is the deceleration's error, and at the truth the
    counts' quantisation: about COUNT_NOISE. `curve`: one more part, the friction curve's
    model against its points measured on these runs (rig_sim/torque_points.py), each weighed
    by its effective variance, times `curve_weight` [counts per unit of mu]; `counts=False`:
    that part alone."""

    def __init__(self, base: Plant, records: Sequence[BusRecord], fitted: Sequence[int] | None = None,
                 brake_off: bool = False, curve: bool = False, counts: bool = True):
        self.base = base
        self.records = tuple(records) if counts else ()
        self.fitted = list(range(len(FITTED))) if fitted is None else list(fitted)
        self.start = coordinates(base, base)
        self.curve_weight = 1.0
        self._picks = []
        for rec in self.records:
            keep, anchor = _picks(rec)
            valid = _steady(rec, base, keep, anchor)
            if brake_off:
                valid &= rec.reply_index[keep] < _first_brake(rec)
            self._picks.append((keep[valid], anchor[valid]))
        self._starts = [starts(rec, np.unique(anchor)) for rec, (_, anchor) in zip(self.records, self._picks,
                                                                                   strict=True)]
        self._lines = [_WindowLines(rec.reply_t_s[keep] - rec.reply_t_s[anchor], anchor)
                       for rec, (keep, anchor) in zip(self.records, self._picks, strict=True)]
        self._never_brakes = [_first_brake(r) == len(r.commands) for r in self.records]
        self.curve = joined([curve_samples(r, base.params) for r in records]) if curve else None
        self.parts = len(self.records) + (self.curve is not None)

    def coords(self, x: np.ndarray) -> np.ndarray:
        """Every FITTED parameter's coordinate: `x` for the fitted ones, `start`'s for the rest."""
        full = self.start.copy()
        full[self.fitted] = x
        return full

    def __call__(self, x: np.ndarray) -> np.ndarray:
        coords = self.coords(x)
        return np.concatenate([self.part(coords, i) for i in range(self.parts)])

    def part(self, coords: np.ndarray, i: int) -> np.ndarray:
        """Part i's residuals at these coordinates of every FITTED parameter."""
        if i == len(self.records):
            assert self.curve is not None  # the last part is the curve's when there is one
            plant = plant_with(self.base, coords)
            model = plant.surface.mu(self.curve.slip)  # type: ignore[arg-type]  # arithmetic only: arrays work
            weights = self.curve.weights(plant.params, plant.surface)
            return self.curve_weight * weights * (model - self.curve.mu(plant.params))
        rec, (keep, anchor), st = self.records[i], self._picks[i], self._starts[i]
        if not len(keep):
            return np.zeros(0)
        w, r = simulate(plant_with(self.base, coords), rec, st, until=int(keep[-1]))
        at = np.searchsorted(st.index, anchor)
        # floor(): a count is the model's angle less half a count on average, at both ends
        lines = self._lines[i]
        return np.concatenate([lines.less_lines((w[keep] - w[anchor]) - (rec.wheel_counts[keep] - st.wheel_counts[at])),
                               lines.less_lines((r[keep] - r[anchor]) - (rec.road_counts[keep] - st.road_counts[at]))])

    def counts_rms(self, coords: np.ndarray) -> float:
        """The runs' RMS residual [counts] at these coordinates."""
        parts = [self.part(coords, i) for i in range(len(self.records))]
        return math.sqrt(float(np.mean(np.concatenate(parts) ** 2))) if parts else 0.0

    def reaches(self, param: int, part: int) -> bool:
        """Whether FITTED[param] can change part `part`'s residuals: the brake reaches no
        run that never brakes (the coast-down), nor the curve's points; these depend on
        the curve and on the road wheel's and the upper wheel's inertia and friction alone."""
        p = FITTED[param]
        if part == len(self.records):
            return p.section == "surface" or p.name in CURVE_POINTS_USE
        return not (param in BRAKE and self._never_brakes[part])

    def groups(self) -> np.ndarray:
        """A label for each residual: its window (a simulated window's residuals share their
        start and their errors; the curve's points their samples)."""
        labels, n = [], 0
        for _, anchor in self._picks:
            _, window = np.unique(anchor, return_inverse=True)
            labels += [window + n, window + n]
            n += int(window.max()) + 1 if len(window) else 0
        if self.curve is not None:
            labels.append(self.curve.group + n)
        return np.concatenate(labels) if labels else np.zeros(0, dtype=np.int64)


class _WindowLines:
    """Each window's best straight line in time taken from a series of residuals: the
    projection that variable projection makes of each start's count and speed."""

    def __init__(self, tau_s: np.ndarray, anchor: np.ndarray):
        _, self.group = np.unique(anchor, return_inverse=True)
        self.tau = tau_s
        n = int(self.group.max()) + 1 if len(self.group) else 0
        s0, s1, s2 = (np.bincount(self.group, tau_s ** k, n) for k in range(3))
        det = s0 * s2 - s1 * s1
        # A window of one residual, or of one time, keeps only its offset out
        self._ok = det > 1e-12 * np.maximum(s0 * s2, 1e-300)
        self._s = (s0, s1, s2, np.where(self._ok, det, 1.0))
        self.n = n

    def less_lines(self, r: np.ndarray) -> np.ndarray:
        s0, s1, s2, det = self._s
        r0, r1 = np.bincount(self.group, r, self.n), np.bincount(self.group, r * self.tau, self.n)
        offset = np.where(self._ok, (s2 * r0 - s1 * r1) / det, r0 / np.maximum(s0, 1.0))
        slope = np.where(self._ok, (s0 * r1 - s1 * r0) / det, 0.0)
        return r - offset[self.group] - slope[self.group] * self.tau


def _first_brake(rec: BusRecord) -> int:
    """The index of the run's first command that brakes (len(commands) if none does)."""
    return next((i for i, c in enumerate(rec.commands) if c.brake_duty > 0.0 or c.request is Request.FULL_BRAKE),
                len(rec.commands))


def _steady(rec: BusRecord, base: Plant, keep: np.ndarray, anchor: np.ndarray) -> np.ndarray:
    """For each residual: its window, from the start to it, never where the rig's state
    changes at an instant that the model would choose for itself, a millisecond earlier or
    later with other parameters, and then be off by a whole window: the residual would
    measure when, not how, and jump as a parameter moves (a Jacobian of steps). Those are
    the unstable side of the friction curve (measured slip between UNSTABLE_SLIP and
    LOCKED_SLIP, or changing faster than SLIP_RATE_PER_S: a lock-up, wherever the peak is;
    the locked wheel itself is kept, mu at slip 1), and the firmware's own switches: the
    drive off at the spin-up speed, the full brake at the minimum speed (the measured road
    speed within SWITCH_MARGIN_S of crossing either)."""
    wheel, road = measured_speeds(rec)
    v1, v2 = wheel * base.params.wheel_radius_m, road * base.params.road_radius_m
    slip = np.where(v2 > 1.0, (v2 - v1) / np.maximum(v2, 1e-9), 0.0)
    t = rec.reply_t_s
    rate = np.abs(np.gradient(slip, t)) if len(t) > 1 else np.zeros(len(t))
    unstable = ((slip > UNSTABLE_SLIP) & (slip < LOCKED_SLIP)) | ((rate > SLIP_RATE_PER_S) & (slip < LOCKED_SLIP))
    # The full brake: where the measured road speed falls through the minimum speed
    above = v2 >= rec.min_speed_kmh * KMH
    for i in np.flatnonzero(above[:-1] & ~above[1:]):
        unstable |= np.abs(t - t[i]) < SWITCH_MARGIN_S
    # The drive off: where the road speed peaks near the spin-up speed (a central difference
    # of the counts rounds the peak off below the threshold itself)
    near = v2 >= rec.spin_up_speed_kmh * KMH - SPIN_UP_BAND_MPS
    edges = np.flatnonzero(np.diff(np.concatenate(([0], near.astype(np.int8), [0]))))
    for lo, hi in zip(edges[::2], edges[1::2], strict=True):
        unstable |= np.abs(t - t[lo + int(np.argmax(v2[lo:hi]))]) < SWITCH_MARGIN_S
    # A spin-up from rest: the drive against the smoothed signs and the cut at zero speed
    driven = np.array([c.drive_duty > 0.0 for c in rec.commands])[rec.reply_index]
    unstable |= driven & (np.hypot(v1, v2) < base.params.friction_fade_speed_mps)
    cum = np.concatenate(([0], np.cumsum(unstable)))
    return (cum[keep + 1] - cum[anchor]) == 0


def _picks(rec: BusRecord) -> tuple[np.ndarray, np.ndarray]:
    """The replies a residual is taken at, and each one's window start."""
    t = rec.reply_t_s
    keep = np.arange(0, len(t), DECIMATE)
    window = np.floor(t[keep] / WINDOW_S).astype(np.int64)
    first = np.concatenate(([True], window[1:] != window[:-1]))
    smooth = smooth_replies(rec)[keep]
    # A window starts at the first smooth reply of its span; one that has none goes on from the last.
    begins = np.zeros(len(keep), dtype=bool)
    pending = True
    for i in range(len(keep)):
        pending = pending or first[i]
        if pending and smooth[i]:
            begins[i], pending = True, False
    begins[0] = True
    anchor = keep[begins][np.cumsum(begins) - 1]
    return keep, anchor


# The worker processes' residual function, set before they fork (a Jacobian column each).
_WORKER: Residuals | None = None


def bounds(fitted: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Each parameter's bounds in its coordinate: BOUNDS as ratios, the jump JUMP_BOUNDS_NM."""
    pairs = [JUMP_BOUNDS_NM if i == JUMP_INDEX else BOUNDS for i in fitted]
    return np.array([lo for lo, _ in pairs]), np.array([hi for _, hi in pairs])


def _part(args: tuple[np.ndarray, int]) -> np.ndarray:
    assert _WORKER is not None  # set by _pool() before the pool forks
    return _WORKER.part(*args)


@contextlib.contextmanager
def _pool(fun: Residuals, jobs: int) -> Iterator[Any]:
    """`jobs` forked processes whose tasks (_part: coordinates, a part index) are `fun`'s parts."""
    global _WORKER
    _WORKER = fun
    try:
        with multiprocessing.get_context("fork").Pool(jobs) as pool:
            yield pool
    finally:
        _WORKER = None


@dataclass(frozen=True)
class StartOutcome:
    """Where one start of the whole fit ended."""
    coords: np.ndarray
    cost_counts: float              # its RMS residual [counts]
    converged: bool
    local_minimum: bool             # ended well above the best start (START_COST_SLACK)
    apart: tuple[str, ...]          # as low as the best, but parameters outside its interval


@dataclass(frozen=True)
class FitResult:
    plant: Plant
    ratios: np.ndarray
    ci: np.ndarray                  # 95 % interval half-width / value, each FITTED parameter; the jump's in N m
    converged: bool                 # the result's start converged
    message: str
    iterations: int                 # Jacobian evaluations
    evaluations: int                # runs simulated, for residuals and the Jacobian's columns
    cost_counts: float              # RMS residual of the last simulated stage [counts]
    # Of the final Jacobian, in the fit's coordinates, at its solution
    singular_values: tuple[np.ndarray, ...]
    cpu_s: float                    # this process and its workers
    wall_s: float
    fitted: tuple[int, ...]         # the FITTED parameters fitted (all but with `only`)
    starts: tuple[StartOutcome, ...] = ()
    disagree: tuple[str, ...] = ()  # parameters that starts as good as the result put elsewhere
    floor_counts: float = 0.0       # the RMS residual the counts' own noise allows (noise_floor_counts)

    @property
    def above_floor(self) -> float:
        """The final RMS residual over the counts' noise floor (1: as good as the counts allow)."""
        return self.cost_counts / self.floor_counts if self.floor_counts > 0 else math.inf

    @property
    def rank(self) -> int:
        return sum(int(np.sum(s > s[0] * 1e-8)) for s in self.singular_values)

    @property
    def condition(self) -> float:
        return max((float(s[0] / s[-1]) if s[-1] > 0 else math.inf) for s in self.singular_values)

    def too_wide(self) -> list[str]:
        """The fitted parameters whose relative interval is wider than MAX_CI (the jump's is absolute)."""
        return [FITTED[i].name for i in self.fitted if i != JUMP_INDEX and not self.ci[i] <= MAX_CI]


BRAKE = tuple(i for i, p in enumerate(FITTED) if p.name.startswith("brake_"))
NOT_BRAKE = tuple(i for i in range(len(FITTED)) if i not in BRAKE)
CURVE = tuple(i for i, p in enumerate(FITTED) if p.section == "surface")
WHEELS_AND_MOTOR = tuple(i for i in NOT_BRAKE if i not in CURVE)
# The fitted parameters the curve's points are computed with (rig_sim/torque_points.py)
CURVE_POINTS_USE = ("wheel_inertia_kgm2", "road_viscous_nms", "road_static_nm")
# Each interval at least what `make bench-identify` measured: the 95th percentile of each
# parameter's error over 20 plants nobody chose (seed 301, commit b4298ad and this fit;
# docs/results.md), relative, the jump's in N m; the lag's and the jump's over 40 (seed 301 and
# the bench of 2026-12-22, seed 537445712, where 0.1 % for the lag refused two good fits). The
# Jacobian's interval (the sandwich over windows) holds the truth for 64 % of those pairs alone:
# the counts' quantisation is no white noise, and the runs pin some parameters (the upper
# wheel's inertia, its static friction, the viscous split, the curve's a and c1) more loosely
# than its curvature says.
INTERVAL_FLOORS = {
    "wheel_inertia_kgm2": 0.04, "wheel_viscous_nms": 0.25, "road_viscous_nms": 0.15, "wheel_static_nm": 0.055,
    "road_static_nm": 0.0065, "brake_gain_nm": 0.0095, "brake_offset_nm": 0.01, JUMP: 0.0115, "brake_lag_per_s": 0.002,
    "stall_torque_nm": 0.007, "no_load_speed_radps": 0.00015, "c1": 0.025, "c4": 0.0025, "a": 0.035, "p": 0.005}
# Where any run was recorded in realtime, the commands reach the firmware at the host's
# jittered times, and the brake's lag moves with them: 13 realtime identifications of the
# brake map on the moved plant (2026-12-25, AMD EPYC; docs/results.md) put it -4.2 % to +1.1 %
# from the truth (+2.6 % once the day before), and the Jacobian's interval, 0.25-5.1 %, held
# the truth in 4 of the 8 where it was printed alone. The other three brake parameters stayed
# within their floors above (at most 0.05 %, 0.21 % and 0.006 N m off).
REALTIME_INTERVAL_FLOORS = {"brake_lag_per_s": 0.045}


def _starts_from(fun: Residuals, coords: np.ndarray, fitted: Sequence[int], n_starts: int) -> list[np.ndarray]:
    """The whole fit's starts, as all FITTED coordinates: the stages' values; the viscous
    frictions' split moved by each of WEAK_SPLIT, their sum at the tyre kept; the fitted
    ones that some residual of `fun` sees each moved at random by up to START_SPREAD (the
    jump by START_JUMP_SPREAD_NM), from START_SEED. `n_starts` of them."""
    base = fun.base
    fitted = list(fitted)
    low, high = bounds(fitted)
    out = [coords.copy()]
    i1, i2 = (next(i for i, p in enumerate(FITTED) if p.name == name) for name in WEAK)
    p = base.params
    if i1 in fitted and i2 in fitted:
        w1, w2 = p.road_radius_m ** 2 / p.wheel_radius_m * p.wheel_viscous_nms, p.wheel_radius_m * p.road_viscous_nms
        for factor in WEAK_SPLIT:
            c = coords.copy()
            c[i1] = coords[i1] * factor
            c[i2] = coords[i2] + (coords[i1] - c[i1]) * w1 / w2  # the same sum at the tyre
            c[fitted] = np.clip(c[fitted], low, high)
            out.append(c)
    rng = np.random.default_rng(START_SEED)
    seen = [i for i in fitted if any(fun.reaches(i, k) for k in range(fun.parts))]  # the others stay as they are
    while len(out) < n_starts:
        c = coords.copy()
        c[seen] = coords[seen] * rng.uniform(1.0 - START_SPREAD, 1.0 + START_SPREAD, len(seen))
        if JUMP_INDEX in seen:
            c[JUMP_INDEX] = coords[JUMP_INDEX] + rng.uniform(-START_JUMP_SPREAD_NM, START_JUMP_SPREAD_NM)
        c[fitted] = np.clip(c[fitted], low, high)
        out.append(c)
    return out[:n_starts]


def used_brake_duties(records: Sequence[BusRecord]) -> np.ndarray:
    """Every brake duty the runs asked for, as the 12-bit PWM applies it, in order."""
    from firmware_protocol.pwm import quantise_duty
    used = {quantise_duty(c.brake_duty) for r in records for c in r.commands
            if c.request in (Request.BRAKE, Request.FULL_BRAKE)}
    return np.array(sorted(used))


def scan_dead_zone(fun: Residuals, coords: np.ndarray, duties: np.ndarray, jobs: int) -> tuple[np.ndarray, float, int]:
    """The jump whose dead zone, at one of the duties used, gives the lowest cost (no jump if
    that is as good), the rest at `coords`; the interval of the jump [N m] that the dead zones within
    DEAD_ZONE_COST_SLACK of it span (and the next duty used each side of them: nothing
    between two duties used can be told apart); and the runs simulated. A dead zone at or
    below offset / gain is no jump (the maker's map): that is a candidate too."""
    plant = plant_with(fun.base, coords)
    gain, offset = plant.params.brake_gain_nm, plant.params.brake_offset_nm
    zero = offset / gain
    start = max(plant.params.brake_dead_zone_duty, zero)
    near = duties[(duties > zero) & (np.abs(duties - start) <= DEAD_ZONE_SCAN)]
    candidates = np.unique(np.concatenate(([zero], near)))
    braking = [k for k, r in enumerate(fun.records) if _first_brake(r) < len(r.commands)]
    if not braking:  # no run brakes: nothing says where the map starts
        return coords, math.inf, 0
    parts = braking + ([len(fun.records)] if fun.curve is not None else [])
    cost: dict[float, float] = {}
    simulated = 0

    def evaluate(u0s: list[float]) -> None:
        nonlocal simulated
        todo = [u for u in u0s if u not in cost]
        trials = []
        for u in todo:
            c = coords.copy()
            c[JUMP_INDEX] = max(gain * u - offset, 0.0)
            trials.append(c)
        with _pool(fun, jobs) as pool:
            got = pool.map(_part, [(c, k) for c in trials for k in parts], chunksize=1)
        simulated += len(trials) * len(braking)
        for n, u in enumerate(todo):
            r = np.concatenate(got[n * len(parts):(n + 1) * len(parts)])
            cost[u] = float(r @ r)

    evaluate(list(candidates[::DEAD_ZONE_STRIDE]) + [float(candidates[-1]), start])
    best = min(cost, key=cost.__getitem__)
    i = int(np.searchsorted(candidates, best))
    evaluate(list(candidates[max(i - DEAD_ZONE_STRIDE, 0):i + DEAD_ZONE_STRIDE + 1]))
    best = min(cost, key=cost.__getitem__)
    good = sorted(u for u, v in cost.items() if v <= cost[best] * (1.0 + DEAD_ZONE_COST_SLACK))
    # Among dead zones the runs cannot tell apart, the map without a jump: just above offset /
    # gain a map gives so little torque that where it starts shows in no count
    if zero in good:
        best = zero
    lo = candidates[max(int(np.searchsorted(candidates, good[0])) - 1, 0)]
    hi = candidates[min(int(np.searchsorted(candidates, good[-1])) + 1, len(candidates) - 1)]
    out = coords.copy()
    out[JUMP_INDEX] = max(gain * best - offset, 0.0)
    half = gain * max(best - lo, hi - best)
    return out, float(half), simulated


class BrakeFromTorquePoints:
    """A stage of fit() that simulates nothing: the brake map and lag from the brake's torque
    points (equation error, rig_sim/torque_points.py)."""


BRAKE_FROM_TORQUE_POINTS = BrakeFromTorquePoints()


def fit(base: Plant, records: Sequence[BusRecord], max_iterations: int = 30, jobs: int = 2,
        only: Sequence[str] | None = None, n_starts: int = FINAL_STARTS) -> FitResult:
    """A start for the whole fit in four stages, each from the last one's values, and then the
    whole fit itself from `n_starts` starts. Two of the stages need no simulation: they use
    what the wheels' decelerations say about the torques (rig_sim/torque_points.py).
    1. the friction curve on its points measured while braking, both sides of the peak,
       which the simulated residuals do not see (the start set's wheels);
    2. the wheels and the motor, simulated, on the replies before each run's first brake
       command (the spin-ups and the coast-down): then the brake cannot trade against
       friction, inertia and motor;
    3. the curve on its points again, with those wheels (the points depend on J1, d2, M20);
    4. the brake map and lag from the brake's torque points (equation error);
    5. everything, simulated on every run, with the curve's points (weighed by the two
       residuals' RMS at its start), from the stages' values and from n_starts-1 more, each
       of them moved from it at random (a fixed seed) by up to START_SPREAD. The lowest
       cost is the result, its Jacobian gives the intervals. A start that ends well above
       it (START_COST_SLACK) ended in a local minimum, and is said; starts that end as low
       but elsewhere, by more than the result's interval, say that the runs do not pin
       those parameters (FitResult.disagree).
    `max_iterations`: residual evaluations per stage and start at most; the fit has
    converged when the result's start has (the cost changing by less than FINAL_TOL).
    `only`: fit these parameters alone, the rest kept at `base`'s, in one plain stage (after
    a brake service, say, from the last fit's file), the whole brake started from its torque
    points; with the curve in it, its points join the runs.
    """
    wall0, cpu0 = time.monotonic(), _cpu_s()
    braking = [r for r in records if _first_brake(r) < len(r.commands)]
    if only:
        chosen = [i for i, p in enumerate(FITTED) if p.name in only]
        stages: list[Residuals | BrakeFromTorquePoints] = [
            Residuals(base, records, chosen, curve=any(i in CURVE for i in chosen))]
        if set(BRAKE) <= set(chosen):  # the whole brake: from its torque points first
            stages.insert(0, BRAKE_FROM_TORQUE_POINTS)
        n_starts = 1
    else:
        wheels = Residuals(base, records, WHEELS_AND_MOTOR, brake_off=True)
        if braking:
            points = Residuals(base, braking, CURVE, curve=True, counts=False)
            stages = [points, wheels, points, BRAKE_FROM_TORQUE_POINTS, Residuals(base, records, curve=True)]
        else:  # nothing brakes: no points of the curve, no torques of the brake, which stay as they start
            stages = [wheels, Residuals(base, records)]
    coords = coordinates(base, base)
    iterations = evaluations = 0
    *leading, final = stages
    for fun in leading:
        if isinstance(fun, BrakeFromTorquePoints):
            plant = plant_with(base, coords)
            braked = fit_brake([brake_samples(r) for r in braking], plant.params)
            coords = coordinates(dataclasses.replace(plant, params=braked), base)
            continue
        fun.start = coords
        result, _, n_jac, n_sim = _least_squares(fun, coords[fun.fitted], STAGE_TOL, max_iterations, jobs,
                                                 jacobian_at_end=False)
        coords = fun.coords(result.x)
        iterations, evaluations = iterations + n_jac, evaluations + n_sim
    if not isinstance(final, Residuals):
        raise TypeError("the last stage is a fit of residuals, never the brake's torque points")
    final.start = coords
    if final.curve is not None and final.records:
        final.curve_weight = _curve_weight(final)
    # The jump is not a parameter a gradient sees: the map changes only where a duty used
    # crosses its dead zone. Each start is the smooth parameters' Levenberg-Marquardt, a scan of
    # the dead zone over the duties used (scan_dead_zone), and the smooth ones again.
    smooth = [i for i in final.fitted if i != JUMP_INDEX]
    scans_jump = len(smooth) < len(final.fitted)
    fitted_all, final.fitted = list(final.fitted), smooth
    duties = used_brake_duties(records)
    outcomes = []
    for k, c0 in enumerate(_starts_from(final, coords, fitted_all, n_starts)):
        c, jump_half = c0, 0.0
        for round_ in range(2 if scans_jump else 1):
            final.start = c
            result, j, n_jac, n_sim = _least_squares(final, c[smooth], FINAL_TOL, max_iterations, jobs,
                                                     jacobian_at_end=k == 0 and round_ == (1 if scans_jump else 0))
            iterations, evaluations = iterations + n_jac, evaluations + n_sim
            c = final.coords(result.x)
            if scans_jump and round_ == 0:
                c, jump_half, n_sim = scan_dead_zone(final, c, duties, jobs)
                evaluations += n_sim
        final.start = c
        outcomes.append((result, j, final.counts_rms(c) if final.records else 0.0, c, jump_half))
    best = min(range(n_starts), key=lambda k: float(outcomes[k][0].fun @ outcomes[k][0].fun))
    result, j, cost, best_coords, jump_half = outcomes[best]
    final.start = best_coords
    if not len(j):  # the Jacobian was taken at the first start's end only
        j = _least_squares(final, result.x, FINAL_TOL, 1, jobs, jacobian_at_end=True)[1]
    half = 1.96 * np.sqrt(np.clip(np.diag(window_covariance(j, result.fun, final.groups())), 0.0, None))
    ci = np.zeros(len(FITTED))  # a parameter not fitted has no interval
    ci[smooth] = half / np.abs(result.x)
    if scans_jump:
        ci[JUMP_INDEX] = jump_half
    floor_of = {**INTERVAL_FLOORS, **(REALTIME_INTERVAL_FLOORS if any(r.realtime for r in records) else {})}
    floors = np.array([floor_of[p.name] for p in FITTED])
    ci[fitted_all] = np.maximum(ci[fitted_all], floors[fitted_all])
    summaries, disagree = compare_starts([(c, rms, res.status > 0) for res, _, rms, c, _ in outcomes], best_coords,
                                         cost, ci, fitted_all)
    final.fitted = fitted_all
    singular = (np.linalg.svd(j, compute_uv=False),)
    return FitResult(plant_with(base, best_coords), best_coords, ci, outcomes[best][0].status > 0,
                     result.message, iterations, evaluations, cost, singular, _cpu_s() - cpu0,
                     time.monotonic() - wall0, tuple(final.fitted), tuple(summaries), disagree,
                     noise_floor_counts(records))


def compare_starts(ends: Sequence[tuple[np.ndarray, float, bool]], best: np.ndarray, best_rms: float,
                   ci: np.ndarray, fitted: Sequence[int]) -> tuple[list[StartOutcome], tuple[str, ...]]:
    """Where each start ended (its coordinates, RMS and whether it converged) against the
    result (`best`, `best_rms`, its intervals `ci`, widened here in place): a start more than
    START_COST_SLACK above the result ended in a local minimum; one as low puts the parameters
    further from the result than its interval `apart`. For the viscous split (WEAK) that
    distance becomes its interval; any other parameter apart is returned, by name: the runs
    do not pin one minimum, and the fit is refused."""
    summaries = []
    for c, rms, converged in ends:
        local = rms > best_rms * (1.0 + START_COST_SLACK)
        apart = [] if local else [i for i in fitted if abs(c[i] - best[i]) > ci[i] * (
            1.0 if i == JUMP_INDEX else abs(best[i]))]
        for i in apart:
            if FITTED[i].name in WEAK:
                ci[i] = max(ci[i], abs(c[i] - best[i]) / abs(best[i]))
        summaries.append(StartOutcome(c, rms, converged, local, tuple(FITTED[i].name for i in apart)))
    return summaries, tuple(sorted({name for o in summaries for name in o.apart} - set(WEAK)))


def noise_floor_counts(records: Sequence[BusRecord]) -> float:
    """The RMS residual that the counts' own noise leaves a perfect model [counts]: each
    run's counts less a local quadratic in the firmware's time over FLOOR_SPAN replies (the
    quantisation, an encoder's jitter), corrected for the quadratic's three degrees of freedom,
    over all runs and both wheels. In time, not in reply number: in realtime the replies come
    at jittered times and a stall loses some, and a quadratic by number is off by the
    deceleration over each gap (it put the floor at 0.75-1.3 counts, 3-5 times the fit's residual). A fit far
    above it has not found the model the counts follow."""
    total, n = 0.0, 0
    half = FLOOR_SPAN // 2
    for rec in records:
        if len(rec.reply_t_s) < FLOOR_SPAN:
            continue
        t = np.lib.stride_tricks.sliding_window_view(rec.reply_t_s, FLOOR_SPAN)
        tau = t - t[:, half:half + 1]
        x = np.stack([np.ones_like(tau), tau, tau * tau], axis=-1)       # windows x replies x 3
        xtx = np.einsum("wki,wkj->wij", x, x)
        ok = np.linalg.cond(xtx) < 1e12  # a window of repeated times cannot fit a quadratic
        for counts in (rec.wheel_counts, rec.road_counts):
            y = np.lib.stride_tricks.sliding_window_view(counts.astype(float), FLOOR_SPAN)
            y = y - y[:, half:half + 1]
            coef = np.linalg.solve(xtx[ok], np.einsum("wki,wk->wi", x[ok], y[ok])[..., None])[..., 0]
            r = -coef[:, 0]  # the centre's residual: its count (0 here) less the quadratic there
            total += float(r @ r) * FLOOR_SPAN / (FLOOR_SPAN - 3)
            n += len(r)
    return math.sqrt(total / n) if n else 0.0


def _curve_weight(fun: Residuals) -> float:
    """Counts per unit of mu: the RMS of the simulated residuals over the points', at the
    stage's start (each part's error in its own unit)."""
    ratios, n = fun.start, len(fun.records)
    counts = math.sqrt(float(np.mean(np.concatenate([fun.part(ratios, i) for i in range(n)]) ** 2)))
    fun.curve_weight = 1.0
    mu = math.sqrt(float(np.mean(fun.part(ratios, n) ** 2)))
    return counts / max(mu, 1e-12)


def window_covariance(j: np.ndarray, residuals: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """The parameters' covariance with the residuals correlated within a group (a window):
    the cluster-robust sandwich (JᵀJ)⁻¹ (Σ_g J_gᵀ r_g r_gᵀ J_g) (JᵀJ)⁻¹, G / (G − 1) of it.
    σ² (JᵀJ)⁻¹ assumes every residual independent: with a window's residuals sharing
    its starting speeds' error it was far too narrow (docs/results.md). Infinite when
    the Jacobian is singular."""
    seen = np.flatnonzero(np.any(j != 0.0, axis=0))  # a column of zeros: a parameter no residual sees
    out = np.full((j.shape[1], j.shape[1]), math.inf)
    if len(seen) < j.shape[1]:
        if len(seen):
            out[np.ix_(seen, seen)] = window_covariance(j[:, seen], residuals, groups)
        return out
    try:
        a_inv = np.linalg.inv(j.T @ j)
    except np.linalg.LinAlgError:
        return out
    scores = np.zeros((int(groups.max()) + 1, j.shape[1]))
    np.add.at(scores, groups, j * residuals[:, None])
    used = int(np.count_nonzero(np.bincount(groups)))
    meat = scores.T @ scores * used / max(used - 1, 1)
    return a_inv @ meat @ a_inv


def _least_squares(fun: Residuals, x0: np.ndarray, tol: float, max_iterations: int, jobs: int,
                   jacobian_at_end: bool = True) -> tuple[Any, np.ndarray, int, int]:
    """levenberg_marquardt on `fun` with the Jacobian's columns in `jobs` processes; the
    result, the Jacobian at its solution (for the intervals; an empty one without
    `jacobian_at_end`: a whole Jacobian more, a tenth of a stage's CPU), how many Jacobians
    it took and how many runs it simulated. A column's part
    that its parameter cannot reach (Residuals.reaches) is not simulated: its difference is 0."""
    jac_calls = simulated = 0
    cache: dict[bytes, list[np.ndarray]] = {}
    everything = list(range(fun.parts))
    with _pool(fun, jobs) as pool:
        def evaluate(points: list[tuple[np.ndarray, list[int]]]) -> list[dict[int, np.ndarray]]:
            """The parts asked for at each point, every part of every point a task of the pool."""
            nonlocal simulated
            tasks = [(k, i) for k, (_, parts) in enumerate(points) for i in parts]
            simulated += sum(i < len(fun.records) for _, i in tasks)
            done = pool.map(_part, [(fun.coords(points[k][0]), i) for k, i in tasks], chunksize=1)
            out: list[dict[int, np.ndarray]] = [{} for _ in points]
            for (k, i), r in zip(tasks, done, strict=True):
                out[k][i] = r
            return out

        def parts_at(x: np.ndarray) -> list[np.ndarray]:
            key = x.tobytes()
            if key not in cache:
                cache.clear()
                got = evaluate([(x, everything)])[0]
                cache[key] = [got[i] for i in everything]
            return cache[key]

        def residuals(x: np.ndarray) -> np.ndarray:
            return np.concatenate(parts_at(x))

        def jacobian(x: np.ndarray) -> np.ndarray:
            nonlocal jac_calls
            jac_calls += 1
            f0 = parts_at(x)
            steps = [JUMP_DIFF_STEP_NM if i == JUMP_INDEX else DIFF_STEP * max(abs(v), 1.0)
                     for i, v in zip(fun.fitted, x, strict=True)]
            # A step that would cross a bound goes the other way
            low, high = bounds(fun.fitted)
            points, spans = [], []
            for i, h in enumerate(steps):
                moved = x.copy()
                moved[i] = x[i] + h if x[i] + h <= high[i] else x[i] - h
                points.append((moved, [k for k in everything if fun.reaches(fun.fitted[i], k)]))
                spans.append(moved[i] - x[i])
            columns = []
            for got, span in zip(evaluate(points), spans, strict=True):
                columns.append(np.concatenate([(got[k] - f0[k]) / span if k in got else np.zeros_like(f0[k])
                                               for k in everything]))
            return np.column_stack(columns)

        low, high = bounds(fun.fitted)
        result = levenberg_marquardt(residuals, jacobian, x0, low, high, tol, max_iterations)
        j = jacobian(result.x) if jacobian_at_end else np.zeros((0, len(x0)))
    return result, j, jac_calls, simulated


@dataclass(frozen=True)
class Solution:
    x: np.ndarray
    fun: np.ndarray                 # the residuals at x
    status: int                     # 1 converged (the cost's relative change under tol), 0 out of evaluations
    message: str
    nfev: int


def levenberg_marquardt(residuals: Any, jacobian: Any, x0: np.ndarray, low: np.ndarray, high: np.ndarray,
                        tol: float, max_evaluations: int) -> Solution:
    """Levenberg-Marquardt with Marquardt's scaling (each parameter by its column's norm)
    within the box [low, high] (a step is clipped to it). scipy's trust-region least_squares,
    which this replaced, stopped in the long valley of the wheels' two viscous frictions
    with its steps shrunk to nothing, where a plain Gauss-Newton step from the same point
    went to the truth (docs/results.md). Converged when an accepted step lowers the cost by
    less than `tol` of it or moves no parameter by LM_STEP_TOL of itself; `max_evaluations`
    residual evaluations at most."""
    x = np.clip(np.asarray(x0, dtype=float), low, high)
    r = residuals(x)
    cost, nfev = float(r @ r), 1
    damping, first, least, most = LM_DAMPING[0], *LM_DAMPING
    del first
    while nfev < max_evaluations:
        j = jacobian(x)
        a, g = j.T @ j, j.T @ r
        # A parameter no residual sees here (a column of zeros: the jump where no duty used lies
        # between the map's start and the step's) is held: damped as if its column were the largest
        diag = np.diag(a)
        scale = np.where(diag > 1e-12 * max(float(diag.max()), 1e-300), diag, max(float(diag.max()), 1.0) * 1e12)
        while nfev < max_evaluations:
            try:
                step = np.linalg.solve(a + damping * np.diag(scale), -g)
            except np.linalg.LinAlgError:
                step = np.zeros_like(x)
            trial = np.clip(x + step, low, high)
            r_trial = residuals(trial)
            nfev += 1
            trial_cost = float(r_trial @ r_trial)
            if np.isfinite(trial_cost) and trial_cost < cost:
                decrease = (cost - trial_cost) / max(cost, 1e-300)
                moved = float(np.max(np.abs(trial - x) / np.maximum(np.abs(x), LM_STEP_FLOOR)))
                x, r, cost = trial, r_trial, trial_cost
                damping = max(damping / 3.0, least)
                if decrease < tol:
                    return Solution(x, r, 1, f"the cost changed by {decrease:.2g} of itself, under {tol:g}", nfev)
                if moved < LM_STEP_TOL:
                    return Solution(x, r, 1, f"the step moved no parameter by {LM_STEP_TOL:g} of itself", nfev)
                break
            damping *= 4.0
            if damping > most or not np.any(trial != x):
                return Solution(x, r, 1, "no step lowers the cost: a minimum", nfev)
    return Solution(x, r, 0, f"{max_evaluations} evaluations without converging", nfev)


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def speeds(angles_counts: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Speeds [rad/s] from angles by a central difference over SPEED_SPAN replies each side."""
    n = SPEED_SPAN
    return _rate(angles_counts[2 * n:] - angles_counts[:-2 * n], t_s[2 * n:] - t_s[:-2 * n])


def fit_percent(measured: np.ndarray, model: np.ndarray) -> float:
    """MATLAB compare's fit: 100 (1 - |y - y_model| / |y - mean(y)|)."""
    return float(100.0 * (1.0 - np.linalg.norm(measured - model) / np.linalg.norm(measured - measured.mean())))


def validate(plant: Plant, rec: BusRecord) -> tuple[float, float]:
    """Fit in percent of wheel and road speed on a run the fit did not see."""
    w, r = simulate(plant, rec)
    t = rec.reply_t_s
    return (fit_percent(speeds(rec.wheel_counts, t), speeds(w, t)),
            fit_percent(speeds(rec.road_counts, t), speeds(r, t)))


def peak_of(plant: Plant) -> tuple[float, float]:
    """The friction curve's peak (slip, mu) of the rig's own surface."""
    surface: RigCurve = plant.surface
    return peak(surface)
