"""The torque points' kinematics (rig_sim/torque_points.py) where replies are missing."""

import dataclasses
import sys
from pathlib import Path

import numpy as np

from rig_sim.params import param_set
from rig_sim.torque_points import MAX_GAP_S, MU_GROUP, curve_samples

sys.path.insert(0, str(Path(__file__).parent))
from test_fit_starts import record  # noqa: E402 - the synthetic run of a test next door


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
