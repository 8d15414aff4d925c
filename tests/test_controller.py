import math

import pytest

from abs_hil.control.brake_map import BrakeMap
from abs_hil.control.controller import ControllerConfig, SlipController
from abs_hil.control.reference import ReferenceSlipTable


def test_brake_map_inverts_b_of_u_above_the_dead_zone():
    bm = BrakeMap()
    for duty in (0.415, 0.5, 0.8, 1.0):
        assert bm.duty(bm.torque_nm(duty)) == pytest.approx(duty)
    assert bm.duty(-1.0) == 0.0
    assert bm.duty(0.01) == pytest.approx(0.415)  # smallest torque the brake can give
    assert BrakeMap(duty_clamp=0.7).duty(100.0) == 0.7


def test_pd_alone_is_eq_7_with_filtered_derivative():
    ctl = SlipController(ControllerConfig(mode="pd", kp_nm=60.0, kd_nms=0.0), 0.001)
    ctl.update(0.2, 0.15)
    assert ctl.tau_c == pytest.approx(60.0 * 0.05)
    assert ctl.tau_n == 0.0
    assert ctl.brake_torque_nm == pytest.approx(3.0)


def test_learning_is_held_while_the_brake_is_saturated_in_the_laws_direction():
    ctl = SlipController(ControllerConfig(kp_nm=1000.0, kd_nms=0.0), 0.001)
    ctl.update(0.3, 0.0)  # tau_c = 300 N m: far above the brake's 9 N m
    assert ctl.learning_held
    assert ctl.net.f == [0.0] * 9
    assert ctl.brake_duty == 1.0


def test_learning_runs_inside_the_actuator_range():
    ctl = SlipController(ControllerConfig(kp_nm=60.0, kd_nms=0.0), 0.001)
    ctl.update(0.2, 0.19)   # tau_c = 0.6 N m
    assert not ctl.learning_held
    assert all(f < 0 for f in ctl.net.f)  # tau_c > 0 lowers f, raising tau = tau_c - tau_n


def test_nan_slip_holds_the_last_command():
    ctl = SlipController(ControllerConfig(), 0.001)
    duty = ctl.update(0.2, 0.1)
    assert ctl.update(0.2, math.nan) == duty
    assert all(math.isfinite(f) for f in ctl.net.f)


def test_reference_table_interpolates_in_speed_and_holds_at_the_ends():
    table = ReferenceSlipTable(((0.0, 0.3), (10.0, 0.2), (20.0, 0.1)))
    assert table.slip_ref(5.0) == pytest.approx(0.25)
    assert table.slip_ref(-3.0) == 0.3
    assert table.slip_ref(40.0) == 0.1
    with pytest.raises(ValueError, match="strictly increasing"):
        ReferenceSlipTable(((0.0, 0.3), (0.0, 0.2)))
