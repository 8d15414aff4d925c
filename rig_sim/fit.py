"""`rig-sim fit`: the rig model fitted to what an identification's runs received on the bus.

Each run (rig_sim/bus_record.py) is re-run through the emulator's own firmware and
physics (RigFirmware, RigPhysics) with candidate parameters: its BrakeCommands applied at
the firmware times they were answered at, the encoders sampled there. The residuals are
the model's unquantised wheel angles against the encoder counts received, both wheels,
taken over windows of WINDOW_S from each window's first sample, every DECIMATE-th reply.
Each window starts from the wheel speeds measured there (multiple shooting), so that a
speed error early in a run does not weigh for the rest of it. The counts'
floor quantisation is modelled by its mean (half a count) and the CAN delay by the
SampleTime the firmware stamps; neither is differentiated through.

Besides the runs, the torques that the wheels' decelerations give (rig_sim/torque_points.py):
points of the friction curve, which fit it, and of the brake's torque, which start it.

scipy's least_squares fits the parameters of FITTED (docs/model.md, "Identifying your
rig", says why each is identifiable and why the others stay fixed) as ratios to the
start set, in the stages fit() lists, with a finite-difference Jacobian whose columns are
computed in parallel. The confidence intervals come from the last stages' Jacobians, as a
sandwich over windows (window_covariance); the fit in percent is MATLAB compare's
normalised RMSE, on wheel and road speed, of a held-out run.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from firmware_protocol.encoder import RAD_PER_COUNT
from firmware_protocol.frames import Request

from .bus_record import BusRecord
from .config import EmulatorConfig, ThresholdConfig
from .firmware import RigFirmware
from .friction import RigCurve, peak
from .plant import Plant
from .torque_points import UNSTABLE_SLIP, brake_samples, curve_samples, fit_brake, joined

WINDOW_S = 0.5
DECIMATE = 5
DIFF_STEP = 2e-3        # relative step of the Jacobian's differences
BOUNDS = (0.2, 5.0)     # each parameter within this ratio of its start value ...
JUMP_BOUNDS = (0.01, 50.0)  # ... the brake's jump from its floor up to 2.5 N m
# The jump moves the dead zone by jump / gain: 5 % of 0.1 N m is about 1.5 steps of the
# 12-bit PWM duty (2.4e-4 each), which the commanded duties must cross to show any effect.
JUMP_DIFF_STEP = 0.05
MAX_CI = 0.10           # a fitted parameter's 95 % interval must be within 10 % of its value
RESET_SPAN = 20         # replies each side of the difference that tells where a window may start
LOCKED_SLIP = 0.95      # beyond UNSTABLE_SLIP and short of a locked wheel, no residual is taken
SMOOTH_RADPS = 0.5      # a window starts only where the two differences agree within this ...
MOVING_RADPS = 2.0      # ... and both wheels turn faster than this
SPEED_SPAN = 10         # replies each side of the central difference that gives speeds (20 ms)


JUMP = "brake_jump_nm"
JUMP_FLOOR_NM = 0.05     # a brake map without a jump (the maker's) starts the fit from this one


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


def plant_with(base: Plant, ratios: Sequence[float] | np.ndarray) -> Plant:
    """`base` with each FITTED parameter multiplied by its ratio."""
    changes: dict[str, dict[str, Any]] = {"rig": {}, "drive": {}, "surface": {}}
    # Plain floats: numpy's scalars would make every operation of the physics' hot path
    # twice as slow (0.47 s against 0.20 s for one run of the PRBS).
    for p, v, r in zip(FITTED, values(base).tolist(), ratios, strict=True):
        changes[p.section][p.name] = v * float(r)
    rig = changes["rig"]
    jump = rig.pop(JUMP)
    gain, offset = rig.get("brake_gain_nm", base.params.brake_gain_nm), rig.get("brake_offset_nm",
                                                                                 base.params.brake_offset_nm)
    rig["brake_dead_zone_duty"] = (offset + jump) / gain
    return Plant(dataclasses.replace(base.params, **rig), dataclasses.replace(base.drive, **changes["drive"]),
                 dataclasses.replace(base.surface, **changes["surface"]))


def values(plant: Plant) -> np.ndarray:
    """The FITTED parameters' values; the jump at least JUMP_FLOOR_NM (its ratios start there)."""
    return np.array([brake_jump_nm(plant) if p.name == JUMP else getattr(_section(plant, p.section), p.name)
                     for p in FITTED])


def brake_jump_nm(plant: Plant) -> float:
    p = plant.params
    return max(p.brake_gain_nm * p.brake_dead_zone_duty - p.brake_offset_nm, JUMP_FLOOR_NM)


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
    fw = RigFirmware(EmulatorConfig(thresholds=ThresholdConfig(rec.spin_up_speed_kmh, rec.min_speed_kmh)), plant)
    last = len(rec.reply_index) - 1 if until is None else until
    answered = iter(rec.reply_index[:last + 1].tolist())
    nxt = next(answered)
    j = 0
    reset_at = dict(zip(resets.index.tolist(), zip(resets.wheel_radps.tolist(), resets.road_radps.tolist(),
                                                   strict=True), strict=True)) if resets is not None else {}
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


START_SPANS = (20, 50, 100, 200)  # replies each side of a start's quadratic: the longest the counts allow
COUNT_NOISE = 1.0 / math.sqrt(12.0)  # a count's floor quantisation [counts RMS]: a quadratic's best residual
START_SLACK = 1.25      # a longer span is taken while its residual stays within this of the shortest's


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
    """The residual vector of a set of runs, as a function of the ratios to `start` of the
    parameters `fitted` (indices into FITTED; the others stay at `start`'s, ratios to
    `base`). One part per run: the simulated angles against the counts. `brake_off`: only
    the replies before the run's first brake command (each run simulated only as far as
    that), for the stage that fits all but the brake. `curve`: one more part, the friction
    curve's model against its points measured on these runs (rig_sim/torque_points.py),
    times `curve_weight` [counts per unit of mu]; `counts=False`: that part alone."""

    def __init__(self, base: Plant, records: Sequence[BusRecord], fitted: Sequence[int] | None = None,
                 brake_off: bool = False, curve: bool = False, counts: bool = True):
        self.base = base
        self.records = tuple(records) if counts else ()
        self.fitted = list(range(len(FITTED))) if fitted is None else list(fitted)
        self.start = np.ones(len(FITTED))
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
        self._never_brakes = [_first_brake(r) == len(r.commands) for r in self.records]
        self.curve = joined([curve_samples(r, base.params) for r in records]) if curve else None
        self.parts = len(self.records) + (self.curve is not None)

    def ratios(self, x: np.ndarray) -> np.ndarray:
        full = self.start.copy()
        full[self.fitted] = x
        return full

    def __call__(self, x: np.ndarray) -> np.ndarray:
        ratios = self.ratios(x)
        return np.concatenate([self.part(ratios, i) for i in range(self.parts)])

    def part(self, ratios: np.ndarray, i: int) -> np.ndarray:
        """Part i's residuals at these ratios of every FITTED parameter."""
        if i == len(self.records):
            assert self.curve is not None  # noqa: S101 - the last part is the curve's when there is one
            plant = plant_with(self.base, ratios)
            model = plant.surface.mu(self.curve.slip)  # type: ignore[arg-type]  # arithmetic only: arrays work
            return self.curve_weight * (model - self.curve.mu(plant.params))
        rec, (keep, anchor), st = self.records[i], self._picks[i], self._starts[i]
        if not len(keep):
            return np.zeros(0)
        w, r = simulate(plant_with(self.base, ratios), rec, st, until=int(keep[-1]))
        at = np.searchsorted(st.index, anchor)
        # floor(): a count is the model's angle less half a count on average, at both ends
        return np.concatenate([(w[keep] - w[anchor]) - (rec.wheel_counts[keep] - st.wheel_counts[at]),
                               (r[keep] - r[anchor]) - (rec.road_counts[keep] - st.road_counts[at])])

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


def _first_brake(rec: BusRecord) -> int:
    """The index of the run's first command that brakes (len(commands) if none does)."""
    return next((i for i, c in enumerate(rec.commands) if c.brake_duty > 0.0 or c.request is Request.FULL_BRAKE),
                len(rec.commands))


def _steady(rec: BusRecord, base: Plant, keep: np.ndarray, anchor: np.ndarray) -> np.ndarray:
    """For each residual: its window, from the start to it, never on the unstable side of the
    friction curve (measured slip between UNSTABLE_SLIP and LOCKED_SLIP). There a wheel locks
    within a few ms, and a model that locks a ms earlier or later is off by a whole window:
    the residual would measure when, not how. The locked wheel itself is kept (mu at slip 1)."""
    wheel, road = measured_speeds(rec)
    v1, v2 = wheel * base.params.wheel_radius_m, road * base.params.road_radius_m
    slip = np.where(v2 > 1.0, (v2 - v1) / np.maximum(v2, 1e-9), 0.0)
    unstable = (slip > UNSTABLE_SLIP) & (slip < LOCKED_SLIP)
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
    starts = np.zeros(len(keep), dtype=bool)
    pending = True
    for i in range(len(keep)):
        pending = pending or first[i]
        if pending and smooth[i]:
            starts[i], pending = True, False
    starts[0] = True
    anchor = keep[starts][np.cumsum(starts) - 1]
    return keep, anchor


# The worker processes' residual function, set before they fork (a Jacobian column each).
_WORKER: Residuals | None = None


def bounds(fitted: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Each parameter's ratio bounds: BOUNDS, the jump JUMP_BOUNDS (it may start at its floor)."""
    pairs = [JUMP_BOUNDS if FITTED[i].name == JUMP else BOUNDS for i in fitted]
    return np.array([lo for lo, _ in pairs]), np.array([hi for _, hi in pairs])


def _part(args: tuple[np.ndarray, int]) -> np.ndarray:
    assert _WORKER is not None  # set by fit() before the pool forks
    return _WORKER.part(*args)


@dataclass(frozen=True)
class FitResult:
    plant: Plant
    ratios: np.ndarray
    ci_rel: np.ndarray              # 95 % interval half-width / value, each FITTED parameter
    converged: bool
    message: str
    iterations: int                 # Jacobian evaluations
    evaluations: int                # runs simulated, for residuals and the Jacobian's columns
    cost_counts: float              # RMS residual of the last simulated stage [counts]
    # Of each final block's Jacobian in ratios at its solution (the curve's points and the
    # simulated runs are fitted apart, so their intervals and ranks are each its own)
    singular_values: tuple[np.ndarray, ...]
    cpu_s: float                    # this process and its workers
    wall_s: float
    fitted: tuple[int, ...]         # the FITTED parameters fitted (all but with `only`)

    @property
    def rank(self) -> int:
        return sum(int(np.sum(s > s[0] * 1e-8)) for s in self.singular_values)

    @property
    def condition(self) -> float:
        return max((float(s[0] / s[-1]) if s[-1] > 0 else math.inf) for s in self.singular_values)

    def too_wide(self) -> list[str]:
        return [p.name for p, ci in zip(FITTED, self.ci_rel, strict=True) if not ci <= MAX_CI]


BRAKE = tuple(i for i, p in enumerate(FITTED) if p.name.startswith("brake_"))
NOT_BRAKE = tuple(i for i in range(len(FITTED)) if i not in BRAKE)
CURVE = tuple(i for i, p in enumerate(FITTED) if p.section == "surface")
WHEELS_AND_MOTOR = tuple(i for i in NOT_BRAKE if i not in CURVE)
# The fitted parameters the curve's points are computed with (rig_sim/torque_points.py)
CURVE_POINTS_USE = ("wheel_inertia_kgm2", "road_viscous_nms", "road_static_nm")
# The stages before the last two to 1e-4 of their cost, those to 1e-6: from the torque
# points' start the result is the same to four digits as with 1e-6 throughout, for 10 %
# less CPU (make bench-identify; docs/results.md).
STAGE_TOL = 1e-4
FINAL_TOL = 1e-6


def fit(base: Plant, records: Sequence[BusRecord], max_iterations: int = 30, jobs: int = 2,
        only: Sequence[str] | None = None) -> FitResult:
    """Seven stages, each from the last one's values. Four need no simulation: they use what
    the wheels' decelerations say about the torques (rig_sim/torque_points.py).
    1. the friction curve on its points measured while braking, both sides of the peak,
       which the simulated residuals do not see (the start set's wheels);
    2. the wheels and the motor, simulated, on the replies before each run's first brake
       command (the spin-ups and the coast-down): then the brake cannot trade against
       friction, inertia and motor;
    3. the curve on its points again, with those wheels (the points depend on J1, d2, M20);
    4. the brake map and lag from the brake's torque points (equation error);
    5. everything, simulated on every run, with the curve's points (weighed by the two
       residuals' RMS at its start): the wheels found with a curve free to move;
    6. the curve on its points, with those wheels, and
    7. everything else on the runs, the curve as 6 left it. The simulated runs do not fit
       the curve in the end: with its peak out of their reach they move c1 and a along a
       valley (docs/model.md), where the points see it.
    Stages 6 and 7 give the intervals, each of its own parameters.
    `max_iterations`: residual evaluations per stage at most; the fit has converged when
    both final stages have (the cost changing by less than FINAL_TOL). `only`: fit these
    parameters alone, the rest kept at `base`'s, in one plain stage (after a brake service,
    say, from the last fit's file), the whole brake started from its torque points; with
    the curve in it, its points join the runs, weighed by the two residuals' RMS at `base`.
    """
    wall0, cpu0 = time.monotonic(), _cpu_s()
    braking = [r for r in records if _first_brake(r) < len(r.commands)]
    if only:
        chosen = [i for i, p in enumerate(FITTED) if p.name in only]
        stages: list[Residuals | None] = [Residuals(base, records, chosen, curve=any(i in CURVE for i in chosen))]
        if set(BRAKE) <= set(chosen):  # the whole brake: from its torque points first
            stages.insert(0, None)
    else:
        points = Residuals(base, braking, CURVE, curve=True, counts=False)
        stages = [points, Residuals(base, records, WHEELS_AND_MOTOR, brake_off=True), points, None,
                  Residuals(base, records, curve=True), points, Residuals(base, records, WHEELS_AND_MOTOR + BRAKE)]
    n_final = 1 if only else 2  # the last stages, whose values and intervals are the result
    ratios = np.ones(len(FITTED))
    ci = np.zeros(len(FITTED))  # a parameter not fitted has no interval
    iterations = evaluations = 0
    converged, messages, singular, cost = [], [], {}, 0.0
    for k, fun in enumerate(stages):
        if fun is None:  # the brake from its torque points
            plant = plant_with(base, ratios)
            braked = fit_brake([brake_samples(r) for r in braking], plant.params)
            ratios = values(dataclasses.replace(plant, params=braked)) / values(base)
            continue
        fun.start = ratios
        if fun.curve is not None and fun.records:
            fun.curve_weight = _curve_weight(fun)
        is_final = k >= len(stages) - n_final
        result, j, n_jac, n_sim = _least_squares(fun, ratios[fun.fitted], FINAL_TOL if is_final else STAGE_TOL,
                                                 max_iterations, jobs, jacobian_at_end=is_final)
        ratios = fun.ratios(result.x)
        iterations += n_jac
        evaluations += n_sim
        if fun.records:
            cost = math.sqrt(float(np.mean(result.fun ** 2)))
        if is_final:
            converged.append(result.status > 0)
            messages.append(result.message)
            singular[k] = np.linalg.svd(j, compute_uv=False)
            ci[fun.fitted] = 1.96 * np.sqrt(np.clip(np.diag(window_covariance(j, result.fun, fun.groups())), 0.0,
                                                    None)) / np.abs(result.x)
    fitted = tuple(sorted({i for f in stages[-n_final:] if f is not None for i in f.fitted}))
    return FitResult(plant_with(base, ratios), ratios, ci, all(converged), "; ".join(messages), iterations,
                     evaluations, cost, tuple(singular.values()), _cpu_s() - cpu0, time.monotonic() - wall0, fitted)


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
    try:
        a_inv = np.linalg.inv(j.T @ j)
    except np.linalg.LinAlgError:
        return np.full((j.shape[1], j.shape[1]), math.inf)
    scores = np.zeros((int(groups.max()) + 1, j.shape[1]))
    np.add.at(scores, groups, j * residuals[:, None])
    used = int(np.count_nonzero(np.bincount(groups)))
    meat = scores.T @ scores * used / max(used - 1, 1)
    return a_inv @ meat @ a_inv


def _least_squares(fun: Residuals, x0: np.ndarray, tol: float, max_iterations: int, jobs: int,
                   jacobian_at_end: bool = True) -> tuple[Any, np.ndarray, int, int]:
    """scipy's least_squares on `fun` with the Jacobian's columns in `jobs` processes; the
    result, the Jacobian at its solution (for the intervals; an empty one without
    `jacobian_at_end`: a whole Jacobian more, a tenth of a stage's CPU), how many Jacobians
    it took and how many runs it simulated. A column's part
    that its parameter cannot reach (Residuals.reaches) is not simulated: its difference is 0."""
    from scipy.optimize import least_squares
    global _WORKER
    _WORKER = fun
    jac_calls = simulated = 0
    cache: dict[bytes, list[np.ndarray]] = {}
    ctx = multiprocessing.get_context("fork")
    everything = list(range(fun.parts))
    try:
        with ctx.Pool(jobs) as pool:
            def evaluate(points: list[tuple[np.ndarray, list[int]]]) -> list[dict[int, np.ndarray]]:
                """The parts asked for at each point, every part of every point a task of the pool."""
                nonlocal simulated
                tasks = [(k, i) for k, (_, parts) in enumerate(points) for i in parts]
                simulated += sum(i < len(fun.records) for _, i in tasks)
                done = pool.map(_part, [(fun.ratios(points[k][0]), i) for k, i in tasks], chunksize=1)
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
                steps = [(JUMP_DIFF_STEP if FITTED[i].name == JUMP else DIFF_STEP) * max(abs(v), 1.0)
                         for i, v in zip(fun.fitted, x, strict=True)]
                points = []
                for i, h in enumerate(steps):
                    xi = x.copy()
                    xi[i] += h
                    points.append((xi, [k for k in everything if fun.reaches(fun.fitted[i], k)]))
                columns = []
                for got, h in zip(evaluate(points), steps, strict=True):
                    columns.append(np.concatenate([(got[k] - f0[k]) / h if k in got else np.zeros_like(f0[k])
                                                   for k in everything]))
                return np.column_stack(columns)

            low, high = bounds(fun.fitted)
            result = least_squares(residuals, x0, jac=jacobian, bounds=(low, high), x_scale="jac", method="trf",
                                   ftol=tol, xtol=tol, gtol=tol, max_nfev=max_iterations)
            j = jacobian(result.x) if jacobian_at_end else np.zeros((0, len(x0)))
    finally:
        _WORKER = None
    return result, j, jac_calls, simulated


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
