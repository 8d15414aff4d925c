"""The torque points' kinematics (rig_sim/torque_points.py) where replies are missing."""

import dataclasses

import numpy as np

from rig_sim.params import param_set
from rig_sim.torque_points import MAX_GAP_S, MU_GROUP, curve_samples

from synthetic_runs import record


def test_no_point_of_the_curve_is_taken_across_a_stall_of_the_replies():
    # 30 replies missing (a realtime loop held up 30 ms): the grid interpolates a straight line
    # there, and a window over it a deceleration that was never measured.
    t = np.arange(3000) * 1e-3
    road = 40.0 * t - 0.5 * 8.0 * t ** 2                       # rad: 40 rad/s, slowing
    rec = record(road * 0.95, road)                               # the upper wheel 5 % behind: braking
    params = param_set("manual")
    whole = curve_samples(rec, params)
    gap = np.arange(1500, 1530)
    kept = np.setdiff1d(np.arange(len(t)), gap)
    holed = dataclasses.replace(rec, reply_index=rec.reply_index[kept], wheel_counts=rec.wheel_counts[kept],
                                road_counts=rec.road_counts[kept])
    assert (t[gap[-1] + 1] - t[gap[0] - 1]) > MAX_GAP_S
    points = curve_samples(holed, params)
    lost = len(whole) - len(points)
    # the window of each point is MU_GROUP samples: those within half of it of the gap go
    assert len(gap) + MU_GROUP - 2 <= lost <= len(gap) + MU_GROUP + 2
    assert len(whole) > 2500


def test_points_on_the_curves_rise_come_from_a_steady_slip_and_past_its_peak_from_any():
    # The slip holds 0.05, steps to 0.15 over 30 ms, holds, then locks up through 0.3-0.9 in
    # 50 ms. Through the first step the window's mean mu is not mu at its mean slip (the curve
    # bends there); past the peak every point is such a transient, and all are kept.
    params = param_set("manual")
    t = np.arange(4000) * 1e-3
    slip = np.interp(t, [0.0, 1.0, 1.03, 2.0, 2.05, 4.0], [0.05, 0.05, 0.15, 0.15, 0.9, 0.9])
    road_radps = 100.0 - 2.0 * t
    wheel_radps = road_radps * params.road_radius_m / params.wheel_radius_m * (1.0 - slip)
    angles = [np.concatenate(([0.0], np.cumsum(w[:-1]) * 1e-3)) for w in (wheel_radps, road_radps)]
    points = curve_samples(record(*angles), params)
    in_the_step = (points.slip > 0.07) & (points.slip < 0.13)
    in_the_lock_up = (points.slip > 0.3) & (points.slip < 0.85)
    assert not in_the_step.any()
    # Derived: 50 ms through 0.3-0.85 of 0.05-0.9 is about 32 points (measured 38: the window
    # stretches the slip it measures there).
    assert in_the_lock_up.sum() > 25
    # the holds themselves, each 970 ms less the windows around the steps (measured 983, 923)
    assert np.sum(np.abs(points.slip - 0.05) < 0.002) > 800
    assert np.sum(np.abs(points.slip - 0.15) < 0.002) > 800
