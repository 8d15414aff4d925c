import dataclasses
import math

import pytest

from rig_sim.friction import ROADS
from rig_sim.open_loop import OpenLoopRun, simulate
from rig_sim.params import PARAM_SETS, param_set
from rig_sim.physics import RigPhysics


def first_time_below(rows, column, threshold):
    return next(r[0] for r in rows if r[column] < threshold)


def test_full_brake_from_180_radps_stops_road_wheel_in_1_5_to_1_8_s_with_maker_set():
    rows = simulate(OpenLoopRun(params="maker", omega0_radps=180.0, brake_duty=1.0, duration_s=2.5))
    # 'Stopped' here: road wheel below 1 rad/s (0.1 m/s); the remaining creep is bearing friction.
    assert 1.5 <= first_time_below(rows, 2, 1.0) <= 1.8
    # ... and the upper wheel locks within about 0.3 s.
    assert 0.2 <= first_time_below(rows, 1, 1.0) <= 0.4


@pytest.mark.parametrize("params", sorted(PARAM_SETS))
def test_states_stay_finite_and_non_negative_through_spin_up_braking_and_standstill(params):
    rig = RigPhysics(param_set(params), ROADS["rig"])
    p = rig.params
    for k in range(12000):
        drive = 1.0 if k < 5000 else 0.0
        brake = 0.0 if k < 5000 else p.brake_torque_nm(1.0)
        rig.step(0.001, brake, drive)
        st = rig.state
        values = (st.wheel_omega_radps, st.road_omega_radps, st.brake_torque_nm, rig.slip)
        assert all(math.isfinite(v) for v in values), (k, st)
        assert st.wheel_omega_radps >= 0.0 and st.road_omega_radps >= 0.0
        assert -1.0 <= rig.slip <= 1.0
    assert rig.state.road_omega_radps < 0.01  # at rest after 7 s of full brake


def test_drive_spins_road_wheel_to_70_kmh_in_a_few_seconds():
    rig = RigPhysics(param_set("maker"), ROADS["rig"])
    threshold = 70 / 3.6 / rig.params.road_radius_m
    for k in range(1, 10001):  # noqa: B007 (k is read after the loop)
        rig.step(0.001, 0.0, 1.0)
        if rig.state.road_omega_radps >= threshold:
            break
    assert 3.0 <= k / 1000 <= 6.0
    assert abs(rig.slip) < 0.02  # the upper wheel rolls along


def test_sub_steps_converge():
    def final(substeps):
        rig = RigPhysics(param_set("manual"), ROADS["rig"], substeps=substeps)
        rig.reset(180.0, 180.0)
        for _ in range(300):
            rig.step(0.001, 3.0)
        return rig.state.wheel_omega_radps, rig.state.road_omega_radps

    coarse, fine = final(10), final(40)
    assert coarse == pytest.approx(fine, rel=1e-4)


def test_brake_torque_follows_first_order_lag_c31():
    p = param_set("manual")
    rows = simulate(OpenLoopRun(params="manual", omega0_radps=150.0, brake_duty=1.0, duration_s=0.2))
    target = p.brake_torque_nm(1.0)
    tau_ms = round(1000 / p.brake_lag_per_s)  # 49 ms
    assert rows[tau_ms][3] == pytest.approx(target * (1 - math.exp(-tau_ms / 1000 * p.brake_lag_per_s)), rel=0.01)


def test_direct_brake_torque_needs_no_actuator():
    rows = simulate(OpenLoopRun(omega0_radps=100.0, brake_duty=None, brake_torque_nm=2.0, duration_s=0.01))
    assert all(r[3] == 2.0 for r in rows[1:])


def test_one_rk4_step_per_period_matches_tenth_millisecond_sub_steps_in_open_loop():
    # The emulator integrates one RK4 step per 1 ms period; the 0.1 ms sub-steps were the
    # reference. Full brake (wheel lock, standstill), partial brake, a direct torque.
    for run in (OpenLoopRun(params="maker", omega0_radps=180.0, brake_duty=1.0, duration_s=4.0),
                OpenLoopRun(params="manual", omega0_radps=180.0, brake_duty=0.7, duration_s=4.0),
                OpenLoopRun(params="maker", omega0_radps=60.0, brake_duty=0.6, duration_s=4.0),
                OpenLoopRun(params="maker", omega0_radps=30.0, brake_duty=None, brake_torque_nm=2.0, duration_s=3.0)):
        coarse, fine = simulate(run), simulate(dataclasses.replace(run, substeps=10))
        for col in (1, 2, 3, 6):  # wheel and road speed, brake torque, road distance
            scale = max(abs(r[col]) for r in fine)
            assert max(abs(a[col] - b[col]) for a, b in zip(coarse, fine, strict=False)) <= 0.005 * scale, (run, col)


def test_a_span_a_little_over_a_period_is_one_step_and_a_long_one_equal_steps():
    # rig-sim fit replays a realtime run's commands at jittered times: a span of 1.3 periods is
    # one RK4 step, not a period and a sliver (two); 5.2 periods are five steps of 1.04 ms.
    from rig_sim.config import EmulatorConfig
    from rig_sim.replay_model import ReplayModel

    def spinning() -> ReplayModel:
        fw = ReplayModel(EmulatorConfig())
        fw.physics.reset(150.0, 150.0 * 0.99)
        return fw

    for span_s, steps in ((1.3e-3, 1), (5.2e-3, 5)):
        fw, reference = spinning(), spinning()
        fw.advance_to(span_s)
        for _ in range(steps):
            reference.physics.step(span_s / steps, 0.0, 0.0)
        assert fw.physics.state == reference.physics.state, span_s
        assert fw.time_s == span_s
