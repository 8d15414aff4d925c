import math

import pytest

from firmware_protocol.encoder import COUNTS_PER_REV, count_delta
from firmware_protocol.pwm import PWM_LEVELS, quantise_duty
from rig_sim.actuator import BrakeActuator, BrakeActuatorConfig
from rig_sim.encoder import encoder_count
from rig_sim.params import param_set

MANUAL = param_set("manual")


def test_duty_below_dead_zone_gives_no_torque():
    assert MANUAL.brake_torque_nm(0.414) == 0.0
    assert MANUAL.brake_torque_nm(0.415) == pytest.approx(15.24 * 0.415 - 6.21)


def test_real_rig_clamp_limits_brake_to_b_of_0_7():
    act = BrakeActuator(MANUAL, BrakeActuatorConfig(duty_clamp=0.7))
    assert act.command(1.0) == pytest.approx(15.24 * 0.7 - 6.21, abs=0.01)
    assert act.applied_duty == pytest.approx(0.7, abs=1 / PWM_LEVELS)


def test_duty_is_quantised_to_12_bits():
    act = BrakeActuator(MANUAL)
    act.command(0.5001234)
    assert act.applied_duty * PWM_LEVELS == pytest.approx(round(act.applied_duty * PWM_LEVELS), abs=1e-9)
    assert quantise_duty(1.7) == 1.0 and quantise_duty(-0.2) == 0.0


def test_dead_time_delays_the_duty_by_whole_periods():
    act = BrakeActuator(MANUAL, BrakeActuatorConfig(dead_time_ms=3))
    applied = [act.command(d) for d in (1.0, 1.0, 1.0, 1.0, 1.0)]
    assert applied[:3] == [0.0, 0.0, 0.0]
    assert applied[3] == pytest.approx(MANUAL.brake_torque_nm(1.0))


def test_encoder_counts_4096_per_revolution_and_wraps_at_32_bits():
    assert encoder_count(2 * math.pi + 1e-9) == COUNTS_PER_REV
    big = (2**32 + 5) * 2 * math.pi / COUNTS_PER_REV + 1e-9
    assert encoder_count(big) == 5


def test_count_delta_is_signed_across_the_wrap():
    assert count_delta(3, 2**32 - 2) == 5
    assert count_delta(2**32 - 2, 3) == -5
    assert count_delta(100, 40) == 60


def test_a_held_duty_maps_as_a_fresh_actuator_maps_it_and_a_new_one_is_mapped_anew():
    # The actuator keeps its last command's torque (rig-sim fit replays long holds): every
    # command must still give what an actuator that never saw the ones before gives.
    held = BrakeActuator(MANUAL, BrakeActuatorConfig(duty_clamp=0.7))
    for duty in (0.5, 0.5, 0.6, 0.6, 0.5, 0.0, 0.0, 0.9, 0.9, 0.5):
        fresh = BrakeActuator(MANUAL, BrakeActuatorConfig(duty_clamp=0.7))
        assert held.command(duty) == fresh.command(duty), duty
        assert held.applied_duty == fresh.applied_duty, duty
