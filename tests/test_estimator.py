"""The speed estimator against the physics' true speeds on an open-loop braking trace."""

import math

import pytest

from abs_hil.control.estimator import EstimatorConfig, SlipEstimator, WheelSpeedTracker, slip_from_speeds, tracker_gains
from firmware_protocol.codec import WHEEL_ENCODERS
from firmware_protocol.encoder import RAD_PER_COUNT, count_delta
from rig_sim.encoder import encoder_count
from rig_sim.friction import ROADS
from rig_sim.params import param_set
from rig_sim.physics import RigPhysics

PERIOD = 0.001


def braking_trace(angle_offset_rad=0.0):
    """Partial then full brake from 180 rad/s: deceleration, wheel lock, release of nothing."""
    p = param_set("maker")
    rig = RigPhysics(p, ROADS["rig"])
    rig.reset(180.0, 180.0)
    rows = []
    for k in range(1500):
        rig.step(PERIOD, p.brake_torque_nm(0.6 if k < 700 else 1.0))
        st = rig.state
        rows.append((st.wheel_omega_radps, encoder_count(st.wheel_angle_rad + angle_offset_rad)))
    return rows


def rms(values):
    return math.sqrt(sum(v * v for v in values) / len(values))


def test_tracker_beats_one_sample_difference_by_far_on_a_braking_trace():
    rows = braking_trace()
    tracker = WheelSpeedTracker(PERIOD, tracker_gains(PERIOD, EstimatorConfig().jerk_noise))
    tracker.reset(180.0)
    tracked = [tracker.update(count) - omega for omega, count in rows]
    diff = [count_delta(c1, c0) * RAD_PER_COUNT / PERIOD - w1
            for (_, c0), (w1, c1) in zip(rows, rows[1:], strict=False)]
    err_tracker, err_diff = rms(tracked[50:]), rms(diff[50:])
    print(f"speed error rms: tracker {err_tracker:.3f} rad/s, one-sample difference {err_diff:.3f} rad/s")
    assert err_tracker < 0.2
    assert err_tracker < err_diff / 4


def test_tracker_is_unaffected_by_the_counter_wrap():
    near_wrap = (2**32 - 3000) * RAD_PER_COUNT
    plain, wrapped = braking_trace(), braking_trace(near_wrap)
    a = WheelSpeedTracker(PERIOD, tracker_gains(PERIOD, 1e6))
    b = WheelSpeedTracker(PERIOD, tracker_gains(PERIOD, 1e6))
    for (_, ca), (_, cb) in zip(plain, wrapped, strict=False):
        assert a.update(ca) == pytest.approx(b.update(cb), abs=1e-6)


def test_slip_estimate_is_zero_below_the_minimum_road_speed_and_clamped():
    assert slip_from_speeds(0.2, 0.0, 0.5) == 0.0
    assert slip_from_speeds(10.0, -5.0, 0.5) == 1.0
    assert slip_from_speeds(10.0, 8.0, 0.5) == pytest.approx(0.2)


def test_calibrated_perimeters_read_about_3_percent_slip_at_equal_angular_speed():
    est = SlipEstimator(EstimatorConfig(distance_conversion="calibrated_perimeter"), PERIOD)
    angle = 0.0
    for _ in range(300):
        angle += 150.0 * PERIOD
        slip = est.update(encoder_count(angle), encoder_count(angle))
    assert slip == pytest.approx(1 - 0.6004 / 0.619, abs=0.002)


def test_a_gap_of_missed_samples_at_a_stop_restarts_from_the_mean_speed_without_overshoot():
    # Decelerate at 150 rad/s^2 to standstill; lose the 10 samples around the stop.
    angle, omega, rows = 0.0, 30.0, []
    for _ in range(600):
        omega = max(omega - 150 * PERIOD, 0.0)
        angle += omega * PERIOD
        rows.append((omega, math.floor(angle / RAD_PER_COUNT)))
    stop = next(n for n, (w, _) in enumerate(rows) if w == 0)
    tracker = WheelSpeedTracker(PERIOD, tracker_gains(PERIOD, EstimatorConfig().jerk_noise))
    tracker.reset(30.0)
    after_gap = []
    for n, (w, count) in enumerate(rows):
        if stop - 5 <= n < stop + 5:
            continue
        speed = tracker.update(count, PERIOD * (11 if n == stop + 5 else 1))
        if n >= stop + 5:
            after_gap.append(abs(speed - w))
    # With the one-period gains across the 11 ms gap the error reaches 1.3 rad/s here.
    assert max(after_gap) < 0.5
    assert tracker.speed_after(10.0) >= 0.0


def test_coasting_without_samples_never_raises_a_speed_estimate():
    # Encoder noise near a stop reads as an acceleration; 40 cycles without a reply (the
    # controller's give-up) must not turn it into a rising road speed.
    est = SlipEstimator(EstimatorConfig(), PERIOD)
    angle = 0.0
    for _ in range(200):  # a road wheel creeping at 3 rad/s
        angle += 3.0 * PERIOD
        count = math.floor(angle / RAD_PER_COUNT) % 16384
        est.update(count, count)
    est.road.accel_radps2 = 300.0  # what a few noisy counts make of it
    last = est.road_speed_mps
    coasted = [(est.coast(n * PERIOD), est.road_speed_mps)[1] for n in range(1, 41)]
    assert max(coasted) <= last
    # A deceleration is still extrapolated, down to standstill and no further.
    est.road.accel_radps2 = -400.0
    assert est.coast(0.002) < last
    assert est.coast(10.0) == 0.0 and est.road_speed_mps == 0.0



def test_a_gap_longer_than_the_counters_wrap_at_speed_keeps_the_speed():
    # WheelEncoders carries 14 bits: at 194 rad/s (70 km/h) the shortest way round is wrong
    # after 65 ms (half a wrap). A bench run's loop held off its CPU that long read +8239
    # counts as -8145, and the tracker's recovery then tripped its overspeed limit.
    bits = WHEEL_ENCODERS.signal_bits["road_count"]
    omega = 194.0
    tracker = WheelSpeedTracker(PERIOD, tracker_gains(PERIOD, 1e6), bits)
    tracker.reset(omega)
    angle = 0.0
    for _ in range(50):
        angle += omega * PERIOD
        tracker.update(int(angle / RAD_PER_COUNT) % (1 << bits))
    for gap_s in (0.065, 0.08, 0.12):
        angle += omega * gap_s
        speed = tracker.update(int(angle / RAD_PER_COUNT) % (1 << bits), gap_s)
        assert speed == pytest.approx(omega, rel=0.01), gap_s
        for _ in range(20):
            angle += omega * PERIOD
            speed = tracker.update(int(angle / RAD_PER_COUNT) % (1 << bits))
            assert speed == pytest.approx(omega, rel=0.02), gap_s
