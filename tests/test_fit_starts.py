"""A window's start (rig_sim.fit.starts): the wheels' speeds where the fit's simulated windows
begin, from the counts around it, which a window's residuals then carry to its end."""

import dataclasses

import numpy as np
import pytest

from firmware_protocol.encoder import RAD_PER_COUNT
from rig_sim.fit import measured_speeds, speeds, starts

from synthetic_runs import record


def test_a_start_in_a_smooth_deceleration_is_far_closer_than_a_difference_of_counts():
    t = np.arange(3000) * 1e-3
    speed0, decel = 30.0, 4.0  # rad/s, rad/s^2: a coast-down's
    angle = speed0 * t - 0.5 * decel * t ** 2
    at = np.arange(300, 2700, 50)
    truth = speed0 - decel * t[at]
    for jitter in (0, 1):
        rec = record(angle, angle * 0.98, jitter)
        fitted = starts(rec, at)
        difference = measured_speeds(rec)[0][at]
        fitted_rms = np.sqrt(np.mean((fitted.wheel_radps - truth) ** 2))
        difference_rms = np.sqrt(np.mean((difference - truth) ** 2))
        # Derived: a line's slope over 401 replies has sqrt(12 / 401^3) / 1 ms of a count's noise,
        # a difference over +-20 replies sqrt(2) / 40 ms: 80 times less; measured 0.0002 against
        # 0.0155 rad/s clean, 0.0006 against 0.052 with a count of jitter.
        assert fitted_rms < difference_rms / 30, (jitter, fitted_rms, difference_rms)
        # ... and the count it starts from, less its noise: the angle's, half a count below it
        # (floor); measured within 0.07 of a count clean, 0.21 with the jitter.
        expected = angle[at] / RAD_PER_COUNT - 0.5
        assert np.max(np.abs(fitted.wheel_counts - expected)) < 0.3


def test_a_start_just_after_a_step_of_the_deceleration_takes_the_short_span():
    t = np.arange(2000) * 1e-3
    step_s = 1.0  # the brake comes on: 4 rad/s^2 becomes 60
    decel = np.where(t < step_s, 4.0, 60.0)
    speed = 30.0 - np.concatenate(([0.0], np.cumsum(decel[:-1]) * 1e-3))
    angle = np.concatenate(([0.0], np.cumsum(speed[:-1]) * 1e-3))
    at = np.array([1030, 1060])  # 30 and 60 ms after the step
    rec = record(angle, angle, 0)
    fitted = starts(rec, at)
    # Measured: a quadratic over +-200 ms across the step is off by 1.3 and 0.8 rad/s; the span
    # taken stops short of the step's kink: 0.024 and 0.028 rad/s off.
    assert np.max(np.abs(fitted.wheel_radps - speed[at])) < 0.06


def test_replies_answered_at_once_at_the_start_give_a_start_at_rest_not_a_crash():
    # A realtime run's first commands, queued before the rig listened, are answered at once:
    # 30 replies with one sample time (rig-sim fit raised LinAlgError on such a run).
    angle = np.concatenate((np.zeros(500), 20.0 * np.arange(2500) * 1e-3))
    rec = record(angle, angle, 0)
    t = rec.command_t_s.copy()
    t[:30] = 0.0
    rec = dataclasses.replace(rec, command_t_s=t)
    fitted = starts(rec, np.array([0, 10, 600]))
    assert np.all(np.isfinite(fitted.wheel_radps)) and np.all(np.isfinite(fitted.wheel_counts))
    assert fitted.wheel_radps[0] == 0.0 and abs(fitted.wheel_radps[2] - 20.0) < 0.01
    assert np.all(np.isfinite(measured_speeds(rec)[0]))
    assert np.all(np.isfinite(speeds(rec.wheel_counts, rec.reply_t_s)))  # the held-out run's fit in percent


def test_the_counts_noise_floor_is_their_quantisation_also_at_jittered_times_with_gaps():
    """rig_sim.fit.noise_floor_counts: a decelerating wheel's counts, floor()ed, leave the
    quantisation, 1/sqrt(12) = 0.289 counts, whether the replies come every ms (lockstep) or at
    jittered times with stalls that lose replies (realtime)."""
    from rig_sim.fit import noise_floor_counts
    rng = np.random.default_rng(11)
    every_ms = np.arange(20000) * 1e-3
    jittered = np.cumsum(1e-3 + rng.uniform(-3e-4, 3e-4, 20000))
    for k in rng.choice(20000, 40, replace=False):  # 40 stalls of 20-70 ms
        jittered[k:] += rng.uniform(0.02, 0.07)
    for t in (every_ms, jittered):
        angle = 150.0 * t - 3.0 * t * t
        rec = dataclasses.replace(record(angle, 0.9 * angle), command_t_s=t - t[0])
        # Measured: 0.2945 both ways (the correction for the quadratic's freedom is the
        # window's mean, not the centre's); by reply number, the fit's floor before 2026-12-22,
        # the jittered replies gave 129 counts.
        assert abs(noise_floor_counts([rec]) - 1 / np.sqrt(12)) < 0.01


def test_starts_that_end_as_low_but_apart_refuse_the_fit_naming_the_parameters():
    """rig_sim.fit.compare_starts: a start that ends as low as the result with a parameter
    further from it than its interval names that parameter (the fit writes nothing); the
    viscous split's interval widens to the distance instead; a start that ended well above the
    result is a local minimum, and says nothing of the intervals."""
    from rig_sim.fit import FITTED, INTERVAL_FLOORS, JUMP_INDEX, START_COST_SLACK, compare_starts
    index = {p.name: i for i, p in enumerate(FITTED)}
    best = np.ones(len(FITTED))
    best[JUMP_INDEX] = 0.3
    ci = np.array([INTERVAL_FLOORS[p.name] for p in FITTED])
    fitted = list(range(len(FITTED)))
    lag, d1, jump = index["brake_lag_per_s"], index["wheel_viscous_nms"], index["brake_jump_nm"]
    within, apart, split, local = best.copy(), best.copy(), best.copy(), best.copy()
    within[lag] = 1 + 0.99 * ci[lag]
    apart[lag] = 1 + 1.01 * ci[lag]
    apart[jump] = 0.3 + 1.01 * ci[jump]  # the jump's interval is in N m
    split[d1] = 1.4
    local[index["a"]] = 2.0
    summaries, disagree = compare_starts([(best, 0.28, True), (within, 0.28, True), (apart, 0.2801, True),
                                          (split, 0.28, True), (local, 0.28 * (1 + 2 * START_COST_SLACK), True)],
                                         best, 0.28, ci, fitted)
    assert disagree == ("brake_jump_nm", "brake_lag_per_s")
    assert [s.apart for s in summaries] == [(), (), ("brake_jump_nm", "brake_lag_per_s"), ("wheel_viscous_nms",), ()]
    assert [s.local_minimum for s in summaries] == [False, False, False, False, True]
    assert ci[d1] == pytest.approx(0.4) and ci[lag] == INTERVAL_FLOORS["brake_lag_per_s"]
