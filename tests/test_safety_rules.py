"""The safety core's rules pinned exactly, at their boundaries: the E2E check and the frame
receiver, the supervisor's every fault and phase, the controller's threshold and limit
check, and the firmware's watchdog, trip, thresholds and state machine. All in-process and
fast, so that mutation testing (make mutation) can judge them; docs/results.md has its score
and every mutant that survives."""

import dataclasses
import math

import pytest

from abs_hil.config import HilConfig, load
from abs_hil.safety.cycle import SAFE_COMMAND, ControlCycle
from abs_hil.safety.supervisor import REPLY_WINDOW_CYCLES, FaultKind, Limits, Phase, Supervisor
from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS, RIG_THRESHOLDS, WHEEL_ENCODERS, FreshnessRule
from firmware_protocol.contract import (
    KMH,
    OVERSPEED_TRIP_RPM,
    RPM,
    STANDSTILL_MAX_COUNTS,
    STANDSTILL_TICKS,
    THRESHOLD_TOLERANCE_RADPS,
    FirmwareLimits,
    Standstill,
    counts_per_window,
)
from firmware_protocol.e2e import COUNTER_MODULO, CRC8_TABLE, E2EChecker, E2EStatus, _table, crc8_prefix
from firmware_protocol.frames import FirmwareState, Request, RigThresholds
from firmware_protocol.receiver import Freshness, StreamReceiver
from rig_sim.config import EmulatorConfig
from rig_sim.firmware_core import WATCHDOG_US

from firmware_harness import CORES, CoreRig
from helpers import ROOT

# -- E2E -----------------------------------------------------------------------------------

def _crc_bitwise(data: bytes, state: int = 0xFF) -> int:
    """CRC-8/SAE-J1850's register, bit by bit (polynomial 0x1D, MSB first): no table."""
    for byte in data:
        state ^= byte
        for _ in range(8):
            state = ((state << 1) ^ 0x1D) & 0xFF if state & 0x80 else (state << 1) & 0xFF
    return state


def test_the_crc_table_and_the_data_id_prefix_are_sae_j1850_computed_bit_by_bit():
    assert _table() == CRC8_TABLE == tuple(_crc_bitwise(bytes([b]), 0) for b in range(256))
    for data_id in (0x0000, 0x00FF, 0xFF00, 0x1A01, 0x1A02, 0xFFFF):
        assert crc8_prefix(data_id) == _crc_bitwise(bytes([data_id & 0xFF, data_id >> 8]))


def test_max_delta_must_be_1_to_14():
    assert E2EChecker(1).max_delta == 1 and E2EChecker(14).max_delta == 14
    for bad in (0, 15):
        with pytest.raises(ValueError, match=rf"^max_delta={bad} out of range, allowed \[1, 14\]$"):
            E2EChecker(bad)


def test_a_jump_beyond_max_delta_is_wrong_sequence_unless_the_frame_was_proved_fresh():
    e2e = E2EChecker(3)
    assert e2e.check(0, True) is E2EStatus.OK
    assert e2e.check(5, True) is E2EStatus.WRONG_SEQUENCE          # by default not fresh
    fresh = E2EChecker(3)
    fresh.check(0, True)
    assert fresh.check(5, True, fresh=True) is E2EStatus.OK_SOME_LOST


def test_counter_15_is_no_counter_value_and_moves_nothing():
    e2e = E2EChecker(3)
    e2e.check(14, True)
    assert e2e.check(COUNTER_MODULO, True) is E2EStatus.WRONG_SEQUENCE   # though "1 after 14"
    assert e2e.check(0, True) is E2EStatus.OK                       # still after 14
    assert e2e.counts[E2EStatus.WRONG_SEQUENCE] == 1


def test_the_stream_resynchronises_only_on_a_frame_that_follows_the_out_of_sequence_one():
    e2e = E2EChecker(3)
    e2e.check(0, True)
    assert e2e.check(8, True) is E2EStatus.WRONG_SEQUENCE           # the candidate: 8
    assert e2e.check(13, True) is E2EStatus.WRONG_SEQUENCE          # 5 after it: beyond max_delta
    assert e2e.check(14, True) is E2EStatus.OK_SOME_LOST            # 1 after 13: a restarted sender
    assert e2e.check(0, True) is E2EStatus.OK


def test_no_new_data_counts_every_period_and_a_reset_starts_the_sequence_afresh():
    e2e = E2EChecker(3)
    assert e2e.no_new_data() is E2EStatus.NO_NEW_DATA and e2e.no_new_data() is E2EStatus.NO_NEW_DATA
    assert e2e.counts[E2EStatus.NO_NEW_DATA] == 2
    e2e.check(2, True)
    e2e.reset()
    assert e2e.check(9, True) is E2EStatus.OK                       # 7 ahead, yet the first after a reset


# -- the receiver -------------------------------------------------------------------------

def test_a_receiver_starts_with_no_data_and_calls_a_bad_length_or_value_a_wrong_crc():
    rx = StreamReceiver(BRAKE_COMMAND)
    assert rx.status is E2EStatus.NO_NEW_DATA
    assert rx.accept(b"\x00" * 7) is None and rx.status is E2EStatus.WRONG_CRC
    undefined = bytearray(BRAKE_COMMAND.encode(SAFE_COMMAND, 0))
    undefined[1] = (undefined[1] & 0x0F) | (7 << 4)                  # Request 7: not defined
    undefined[0] = BRAKE_COMMAND.encode(SAFE_COMMAND, 0)[0]          # the CRC, fixed below
    from firmware_protocol.e2e import crc8_sae_j1850
    undefined[0] = crc8_sae_j1850(bytes(undefined[1:]), crc8_prefix(BRAKE_COMMAND.data_id))
    for _ in range(2):
        assert rx.accept(bytes(undefined)) is None and rx.status is E2EStatus.WRONG_CRC
    assert (rx.wrong_length, rx.undefined_value, rx.rejected) == (1, 2, 3)


def test_freshness_refuses_a_repeat_and_a_replay_until_a_whole_window_has_passed():
    rule = FreshnessRule("sequence", 4096, 3, 0.5)
    now = [0.0]
    fresh = Freshness(rule, ("sequence",), lambda: now[0])
    assert fresh((10,))
    now[0] = 0.5                                   # exactly the window: still judged
    assert not fresh((10,))                        # the same value again: a repeat
    assert not fresh((9,))                         # behind: a replay
    assert fresh((13,))                            # 3 ahead of 10: fresh (then its time is 0.5)
    now[0] = 1.0 + 1e-9                            # more than a window without a fresh frame
    assert fresh((500,))                           # a new start


# -- the supervisor -----------------------------------------------------------------------

LIMITS = Limits(min_speed_mps=3.0, overspeed_mps=23.6, max_missed_replies=40, max_overruns=25,
                status_timeout_cycles=100, min_replies_per_window=100, connect_timeout_cycles=1000,
                spin_up_mps=19.444)


def connected(repeat: bool = False, k: int = 0) -> Supervisor:
    """A supervisor that has just connected (reply and status in cycle k) and left RESTART."""
    sup = Supervisor(LIMITS, repeat=repeat) if repeat else Supervisor(LIMITS)
    sup.note_reply(True)
    sup.step(k, 0.0, FirmwareState.IDLE, True, True)
    assert sup.connected and sup.phase is Phase.SPIN_UP
    return sup


def test_a_new_supervisor_is_in_restart_knowing_nothing():
    sup = Supervisor(LIMITS)
    assert (sup.phase, sup.connected, sup.last_reply_ok, sup.repeat, sup.fault) == (Phase.RESTART, False, False, False,
                                                                                     None)
    assert (sup.runs_completed, sup.missed_streak, sup.overrun_streak, sup.cycles_since_status) == (0, 0, 0, 0)
    assert sup.brake_start_cycle is None and sup.connected_cycle is None


def test_it_connects_only_on_a_reply_and_a_status_and_only_then_leaves_restart():
    sup = Supervisor(LIMITS)
    sup.note_reply(False)
    sup.step(0, 0.0, FirmwareState.IDLE, True, True)          # a status, no reply
    assert not sup.connected and sup.phase is Phase.RESTART
    sup.note_reply(True)
    sup.step(1, 0.0, None, False, True)                        # a reply, no status yet
    assert not sup.connected and sup.phase is Phase.RESTART
    sup.note_reply(True)
    sup.step(2, 0.0, FirmwareState.IDLE, True, True)
    assert sup.connected and sup.connected_cycle == 2 and sup.phase is Phase.SPIN_UP


def test_nobody_answering_is_a_fault_in_the_cycle_after_the_connect_timeout_not_before():
    sup = Supervisor(LIMITS)
    for k in range(LIMITS.connect_timeout_cycles + 1):
        sup.note_reply(False)
        sup.step(k, 0.0, None, False, True)                    # no status for 1000 cycles: not STATUS_LOST
    assert sup.fault is None
    sup.note_reply(False)
    assert sup.step(LIMITS.connect_timeout_cycles + 1, 0.0, None, False, True) is Request.RELEASE
    assert sup.fault.kind is FaultKind.NO_ANSWER
    assert sup.fault.detail == ("nobody answered within 1000 ms of the first command: check that the rig is powered "
                                "and on this bus, or that rig-sim runs with the same channel and port")


def test_the_rig_must_report_its_limits_within_the_connect_timeout_counted_from_the_connection():
    sup = Supervisor(LIMITS)
    sup.note_reply(True)
    sup.step(500, 0.0, FirmwareState.IDLE, True, False)        # connected at cycle 500, no limits yet
    for k in range(501, 500 + LIMITS.connect_timeout_cycles + 1):
        sup.note_reply(True)
        sup.step(k, 0.0, FirmwareState.IDLE, k % 10 == 0, False)
    assert sup.phase is Phase.RESTART and sup.fault is None
    sup.note_reply(True)
    sup.step(500 + LIMITS.connect_timeout_cycles + 1, 0.0, FirmwareState.IDLE, False, False)
    assert sup.fault.kind is FaultKind.THRESHOLDS and sup.phase is Phase.FAULT


def test_the_41st_missed_reply_in_a_row_is_the_fault_counting_from_the_connection():
    sup = connected()
    for _ in range(1, 41):
        sup.note_reply(False)
    assert sup.fault is None and sup.missed_streak == 40
    sup.note_reply(False)
    assert sup.fault.kind is FaultKind.REPLIES_LOST
    assert sup.fault.detail.startswith("no usable WheelEncoders reply for 41 cycles in a row")


def _share_fault_at(pattern) -> int | None:
    """The reply noted (counting from 1) at which a connected supervisor's reply share fails."""
    sup = connected()
    for n in range(1, 3 * REPLY_WINDOW_CYCLES + 1):
        sup.note_reply(pattern(n))
        if sup.fault is not None:
            assert sup.fault.kind is FaultKind.REPLY_SHARE, sup.fault
            return n
    return None


def test_the_reply_share_is_judged_from_the_500th_reply_on_below_100_usable():
    assert _share_fault_at(lambda n: n % 5 == 0) is None                   # 100 of every 500: enough
    assert _share_fault_at(lambda n: n % 5 == 0 and n != 250) == REPLY_WINDOW_CYCLES  # 99 of the first 500
    # The window slides: 500 good ones first, then one in six; it fails once the good ones have left it.
    failed = _share_fault_at(lambda n: n <= REPLY_WINDOW_CYCLES or n % 6 == 0)
    assert failed is not None and 2 * REPLY_WINDOW_CYCLES - 100 < failed <= 2 * REPLY_WINDOW_CYCLES


def test_the_26th_overrun_in_a_row_is_the_fault_and_one_on_time_cycle_starts_the_count_again():
    sup = connected()
    for _ in range(25):
        sup.note_skipped(1)
    sup.note_skipped(0)
    for _ in range(25):
        sup.note_skipped(3)
    assert sup.fault is None and sup.overrun_streak == 25
    sup.note_skipped(1)
    assert sup.fault.kind is FaultKind.OVERRUN and sup.fault.detail == "the 1 ms loop overran 26 cycles in a row"


def test_periods_skipped_after_a_cycle_without_a_reply_are_missed_replies_and_not_overruns():
    sup = connected()
    sup.note_skipped(1)                       # after a usable reply: the loop's own overrun
    assert sup.overrun_streak == 1 and sup.missed_streak == 0
    for _ in range(20):                       # a silent rig: each cycle waits out the deadline and skips one
        sup.note_reply(False)
        sup.note_skipped(1)
    assert sup.fault is None and sup.missed_streak == 40 and sup.overrun_streak == 1
    sup.note_reply(False)                     # the 41st period without a reply
    assert sup.fault.kind is FaultKind.REPLIES_LOST
    assert sup.fault.detail.startswith("no usable WheelEncoders reply for 41 cycles in a row")
    sup = connected()
    sup.note_reply(False)
    sup.note_skipped(40)                      # 41 periods: a wait past the deadline, then a stall of 40
    assert sup.fault.kind is FaultKind.REPLIES_LOST and sup.missed_streak == 41
    sup.note_reply(True)
    sup.note_skipped(0)
    assert sup.missed_streak == 0 and sup.overrun_streak == 0


def test_before_the_first_answer_skipped_periods_are_neither_missed_replies_nor_overruns():
    sup = Supervisor(LIMITS)
    for _ in range(LIMITS.max_overruns + 1):
        sup.note_reply(False)
        sup.note_skipped(LIMITS.max_missed_replies + 1)
    assert sup.fault is None and sup.missed_streak == 0 and sup.overrun_streak == 0


def test_status_lost_is_the_101st_cycle_without_a_fresh_status_and_a_fresh_one_resets_the_count():
    sup = connected()
    for k in range(1, 101):
        sup.note_reply(True)
        sup.step(k, 5.0, FirmwareState.SPIN_UP, False, True)
    assert sup.fault is None and sup.cycles_since_status == 100
    sup.note_reply(True)
    sup.step(101, 5.0, FirmwareState.SPIN_UP, True, True)          # fresh: the count starts again
    assert sup.cycles_since_status == 0
    for k in range(102, 203):
        sup.note_reply(True)
        sup.step(k, 5.0, FirmwareState.SPIN_UP, False, True)
    assert sup.fault.kind is FaultKind.STATUS_LOST and sup.fault.detail == "no RigStatus for 101 ms"


def test_a_safe_firmware_is_a_fault_and_the_overspeed_limit_is_strictly_above():
    sup = connected()
    sup.note_reply(True)
    sup.step(1, LIMITS.overspeed_mps, FirmwareState.SPIN_UP, True, True)   # at the limit: not above it
    assert sup.fault is None
    sup.note_reply(True)
    sup.step(2, LIMITS.overspeed_mps + 0.01, FirmwareState.SPIN_UP, True, True)
    assert sup.fault.kind is FaultKind.OVERSPEED
    safe = connected()
    safe.note_reply(True)
    safe.step(1, 5.0, FirmwareState.SAFE, True, True)
    assert safe.fault.kind is FaultKind.FIRMWARE_SAFE
    assert safe.fault.detail == "the rig firmware went to SAFE (watchdog or overspeed trip)"


def test_the_phases_change_at_their_thresholds_exactly():
    sup = connected()
    sup.note_reply(True)
    sup.step(1, LIMITS.spin_up_mps - 1e-6, FirmwareState.SPIN_UP, True, True)
    assert sup.phase is Phase.SPIN_UP
    sup.step(2, LIMITS.spin_up_mps, FirmwareState.SPIN_UP, False, True)     # reached: ABS
    assert sup.phase is Phase.ABS and sup.brake_start_cycle == 2
    assert sup.seconds_braking(602, 0.001) == pytest.approx(0.6)
    sup.step(3, LIMITS.min_speed_mps, FirmwareState.BRAKING, False, True)   # at the minimum: still ABS
    assert sup.phase is Phase.ABS
    sup.step(4, 10.0, FirmwareState.FULL_BRAKE, True, True)                 # the firmware's full brake
    assert sup.phase is Phase.FULL_BRAKE
    sup.step(5, 1.0, FirmwareState.FULL_BRAKE, False, True)
    assert sup.phase is Phase.FULL_BRAKE and sup.runs_completed == 0
    sup.step(6, 0.0, FirmwareState.STOPPED, True, True)
    assert sup.phase is Phase.STOPPED and sup.runs_completed == 1


def test_a_stopped_firmware_ends_only_a_full_brake_and_not_braking_never_counts_as_braking():
    sup = connected()
    assert sup.seconds_braking(1000, 0.001) == 0.0
    sup.step(1, 10.0, FirmwareState.STOPPED, True, True)                   # STOPPED while spinning up: no run
    assert sup.phase is Phase.SPIN_UP and sup.runs_completed == 0
    sup.step(2, 19.5, FirmwareState.BRAKING, True, True)
    sup.step(3, 10.0, FirmwareState.STOPPED, True, True)                   # nor while in ABS
    assert sup.phase is Phase.ABS


def test_repeated_runs_go_back_to_restart_and_count_one_each():
    sup = connected(repeat=True)
    for run in range(2):
        k = 100 * run + 1
        sup.step(k, 19.5, FirmwareState.BRAKING, True, True)
        sup.step(k + 1, 1.0, FirmwareState.FULL_BRAKE, True, True)
        sup.step(k + 2, 0.0, FirmwareState.STOPPED, True, True)
        assert sup.phase is Phase.RESTART and sup.runs_completed == run + 1
        sup.step(k + 3, 0.0, FirmwareState.IDLE, True, True)
        assert sup.phase is Phase.SPIN_UP and sup.brake_start_cycle is None


def test_restart_waits_for_an_idle_firmware():
    sup = Supervisor(LIMITS)
    sup.step(0, 0.0, FirmwareState.IDLE, True, True)                       # IDLE, but no reply: not connected
    assert sup.phase is Phase.RESTART
    sup.note_reply(True)
    sup.step(1, 0.0, FirmwareState.STOPPED, True, True)                    # connected, the rig still STOPPED
    assert sup.connected and sup.phase is Phase.RESTART


# -- the controller's check of the rig's reported thresholds and limits --------------------

def _reported(cfg: HilConfig, **changes) -> RigThresholds:
    r2 = cfg.estimator.road_radius_m
    ex = cfg.experiment
    return RigThresholds(0, ex.spin_up_speed_kmh * KMH / r2, ex.min_speed_kmh * KMH / r2, OVERSPEED_TRIP_RPM * RPM,
                         cfg.controller.brake.duty_clamp)._replace(**changes)


def test_the_thresholds_must_match_within_half_a_step_and_one_count_per_window():
    cfg = HilConfig()
    cycle = ControlCycle(cfg)
    r2 = cfg.estimator.road_radius_m
    spin_up = cfg.experiment.spin_up_speed_kmh * KMH / r2
    minimum = cfg.experiment.min_speed_kmh * KMH / r2
    allowed = THRESHOLD_TOLERANCE_RADPS  # 0.2 rad/s (half a DBC step) + 0.153 rad/s (a count per 10 ms)
    assert allowed == pytest.approx(0.2 + 2 * math.pi / 4096 / 0.010)
    assert cycle._check_thresholds(_reported(cfg)) == ""
    assert cycle._check_thresholds(_reported(cfg, spin_up_speed_radps=spin_up + allowed * 0.999)) == ""
    assert cycle._check_thresholds(_reported(cfg, spin_up_speed_radps=spin_up - allowed * 0.999)) == ""
    assert cycle._check_thresholds(_reported(cfg, spin_up_speed_radps=spin_up + allowed * 1.001)) == (
        f"the firmware's spin-up speed threshold is {(spin_up + allowed * 1.001) * r2 / KMH:.1f} km/h, the "
        "experiment expects 70 km/h")
    low = minimum - allowed * 1.001
    assert cycle._check_thresholds(_reported(cfg, min_speed_radps=low)) == (
        f"the firmware's minimum speed threshold is {low * r2 / KMH:.1f} km/h, the experiment expects 10.8 km/h")
    # what the firmware reports for the experiment's own thresholds passes
    lim = FirmwareLimits.from_speeds(spin_up, minimum, OVERSPEED_TRIP_RPM * RPM, 1.0)
    step = RIG_THRESHOLDS.resolution["spin_up_speed_radps"]
    assert cycle._check_thresholds(_reported(cfg, spin_up_speed_radps=lim.spin_up_raw * step,
                                             min_speed_radps=lim.min_speed_raw * step)) == ""


def test_the_rigs_clamp_and_trip_are_judged_one_sided_within_one_dbc_step():
    cfg = load(str(ROOT / "configs/rig.yaml"))   # clamp 0.7, overspeed 80 km/h
    cycle = ControlCycle(cfg)
    step = RIG_THRESHOLDS.resolution
    assert cycle._check_thresholds(_reported(cfg, brake_duty_clamp=0.5)) == ""          # clamps harder: fine
    assert cycle._check_thresholds(_reported(cfg, brake_duty_clamp=0.7 + step["brake_duty_clamp"])) == ""
    assert cycle._check_thresholds(_reported(cfg, brake_duty_clamp=0.7 + 1.01 * step["brake_duty_clamp"])) \
        .startswith("the rig's brake duty clamp is 0.701, above the controller's 0.7")
    r2 = cfg.estimator.road_radius_m
    limit = 80.0 * KMH / r2
    assert cycle._check_thresholds(_reported(cfg, overspeed_limit_radps=limit + step["overspeed_limit_radps"])) == ""
    assert cycle._check_thresholds(_reported(cfg, overspeed_limit_radps=limit + 0.99 * step["overspeed_limit_radps"])) \
        == ("the rig's overspeed trip is 80.1 km/h, at or below the controller's overspeed limit 80 km/h "
            "(experiment.overspeed_kmh): the rig must trip above it")
    assert cycle._check_thresholds(_reported(cfg, overspeed_limit_radps=limit - 10.0)).startswith(
        "the rig's overspeed trip is 76.4 km/h")


def test_a_bad_report_is_a_thresholds_fault_in_the_cycle_it_comes_and_the_command_is_safe():
    from firmware_protocol.codec import E2ESender
    from firmware_protocol.frames import RigStatus, WheelEncoders
    cfg = HilConfig()
    cycle = ControlCycle(cfg)
    status, replies, limits = E2ESender(RIG_STATUS), E2ESender(WHEEL_ENCODERS), E2ESender(RIG_THRESHOLDS)
    cycle.begin(0)
    cycle.on_frame(RIG_STATUS.frame_id, status.encode(RigStatus(FirmwareState.IDLE, 0, 0, 0, 0, 0, 0.0, 0.0, 0)))
    cycle.on_frame(WHEEL_ENCODERS.frame_id, replies.encode(WheelEncoders(0, 0, 0, 0)))
    cycle.on_frame(RIG_THRESHOLDS.frame_id, limits.encode(_reported(cfg, brake_duty_clamp=cfg.controller.brake
                                                                          .duty_clamp - 0.5)._replace(
        overspeed_limit_radps=1.0)))
    assert cycle.compute() == SAFE_COMMAND
    assert cycle.supervisor.fault.kind is FaultKind.THRESHOLDS and cycle.fault_cycle == 0


# -- the firmware ---------------------------------------------------------------------------
# Each rule of the firmware core, at its edges, on both cores (the C one a rig runs and its
# Python twin) through the core's own interface: ticks, a microsecond clock, counters, frames.

@pytest.fixture(params=sorted(CORES))
def core(request):
    return request.param


def settle(rig: CoreRig, window: int) -> None:
    """Ten ticks whose road counts add up to `window`: the speed window then holds exactly it."""
    q, r = divmod(window, 10)
    for k in range(10):
        rig.road_per_tick = q + (k >= 10 - r)
        rig.tick()
    assert rig.field("road_speed_counts") == window


def test_the_watchdog_trips_more_than_50_ms_after_the_last_command_and_latches_safe(core):
    rig = CoreRig(core)
    rig.spin_up()
    last = rig.field("last_command_us")
    assert rig.core.tick(last + WATCHDOG_US, rig.wheel, rig.road).state is FirmwareState.BRAKING  # exactly 50 ms
    rig.t_us = last + WATCHDOG_US + 1
    rig.out = rig.core.tick(rig.t_us, rig.wheel, rig.road)
    assert rig.state is FirmwareState.SAFE and rig.field("fault_watchdog") and rig.out.brake_pwm == 0
    rig.command(Request.SPIN_UP, drive_raw=4095)                      # latched: only RESET leaves SAFE
    assert rig.state is FirmwareState.SAFE and rig.out.drive_pwm == 0
    rig.command(Request.RESET)
    assert rig.state is FirmwareState.IDLE and not rig.field("fault_watchdog") and rig.field("bad_frames") == 0


def test_an_idle_firmware_has_no_watchdog_to_trip(core):
    rig = CoreRig(core)
    rig.command(Request.RESET)
    rig.tick(1000)
    assert rig.state is FirmwareState.IDLE and not rig.field("fault_watchdog")


def test_the_overspeed_trip_zeroes_the_outputs_and_refuses_reset_until_the_road_wheel_stands(core):
    rig = CoreRig(core)
    rig.command(Request.RESET)
    rig.command(Request.SPIN_UP, drive_raw=4095)
    over = rig.limits.overspeed_counts
    settle(rig, over)                                                 # at the trip: not above it
    assert rig.state is FirmwareState.BRAKING and not rig.field("fault_overspeed")
    rig.command(Request.BRAKE, brake_raw=1000, tick=False)
    rig.road_per_tick = over // 10 + 1
    rig.tick(10)                                                      # one count a tick above it
    assert rig.field("fault_overspeed") and rig.state is FirmwareState.SAFE
    assert rig.out.brake_pwm == 0 and rig.out.drive_pwm == 0          # drive off, brake released
    rig.road_per_tick = 0
    rig.tick(11)
    rig.command(Request.RESET)
    assert rig.state is FirmwareState.SAFE                            # refused until it has stood 0.5 s
    rig.tick(STANDSTILL_TICKS - 13)
    assert rig.field("fault_overspeed")
    rig.tick(1)
    assert not rig.field("fault_overspeed")
    rig.command(Request.RESET)
    assert rig.state is FirmwareState.IDLE


def test_braking_ends_in_full_brake_below_the_minimum_and_stopped_after_half_a_second_standing(core):
    rig = CoreRig(core)
    rig.spin_up()
    minimum = rig.limits.min_speed_counts
    settle(rig, minimum)                                              # at the minimum: still BRAKING
    assert rig.state is FirmwareState.BRAKING
    rig.command(Request.BRAKE, brake_raw=1000, tick=False)
    assert rig.out.brake_pwm == 1000                                  # BRAKING applies the controller's duty
    settle(rig, minimum - 1)
    assert rig.state is FirmwareState.FULL_BRAKE and rig.out.brake_pwm == rig.limits.brake_clamp_pwm
    rig.command(Request.BRAKE, brake_raw=100, drive_raw=4095)         # full brake, no drive, whatever is asked
    assert rig.out.brake_pwm == rig.limits.brake_clamp_pwm and rig.out.drive_pwm == 0
    rig.road_per_tick = 0                                             # it stands from the last tick that moved
    held = 0
    while rig.state is FirmwareState.FULL_BRAKE and held <= STANDSTILL_TICKS:
        rig.command(Request.FULL_BRAKE)
        held += 1
    assert rig.state is FirmwareState.STOPPED and held == STANDSTILL_TICKS  # 500 ticks after it
    assert rig.out.brake_pwm == 0 and rig.out.drive_pwm == 0


def test_full_brake_stops_on_a_road_counter_that_dithers_within_two_counts_and_a_third_starts_over(core):
    rig = CoreRig(core)
    rig.spin_up()
    settle(rig, rig.limits.min_speed_counts - 1)
    assert rig.state is FirmwareState.FULL_BRAKE
    rig.road_per_tick = 0
    stood = rig.road                    # the last tick that moved: the hold's anchor

    def dither(around: int, ticks: int) -> int:
        """Commands a tick, the counter at around +/- STANDSTILL_MAX_COUNTS in turn, until STOPPED."""
        for n in range(1, ticks + 1):
            rig.road = (around + (STANDSTILL_MAX_COUNTS if n % 2 else -STANDSTILL_MAX_COUNTS)) & 0xFFFFFFFF
            rig.command(Request.FULL_BRAKE)
            if rig.state is FirmwareState.STOPPED:
                return n
        return 0

    assert dither(stood, STANDSTILL_TICKS // 2) == 0
    rig.road = stood + STANDSTILL_MAX_COUNTS + 1    # one count more than the dither: the hold starts over
    rig.command(Request.FULL_BRAKE)
    assert rig.state is FirmwareState.FULL_BRAKE
    assert dither(rig.road, 2 * STANDSTILL_TICKS) == STANDSTILL_TICKS


def test_the_spin_up_ends_at_its_threshold_exactly(core):
    rig = CoreRig(core)
    rig.command(Request.SPIN_UP, drive_raw=2000)
    assert rig.out.drive_pwm == 2000
    settle(rig, rig.limits.spin_up_counts - 1)                       # one count short: still spinning up
    assert rig.state is FirmwareState.SPIN_UP
    settle(rig, rig.limits.spin_up_counts)                           # the threshold exactly
    assert rig.state is FirmwareState.BRAKING and rig.out.drive_pwm == 0


def test_requests_act_only_in_the_states_that_allow_them(core):
    rig = CoreRig(core)
    rig.command(Request.FULL_BRAKE, brake_raw=4095)                  # IDLE: nothing to fully brake
    assert rig.state is FirmwareState.IDLE and rig.out.brake_pwm == 0
    rig.command(Request.RELEASE)
    assert rig.state is FirmwareState.IDLE
    rig.command(Request.SPIN_UP, drive_raw=1600)
    assert rig.state is FirmwareState.SPIN_UP and rig.out.drive_pwm == 1600
    rig.command(Request.SPIN_UP, drive_raw=2400)                      # the duty follows the command
    assert rig.out.drive_pwm == 2400
    rig.command(Request.FULL_BRAKE, brake_raw=4095)                  # not while spinning up
    assert rig.state is FirmwareState.SPIN_UP
    rig.command(Request.RELEASE)                                      # RELEASE ends every active state
    assert rig.state is FirmwareState.IDLE and rig.out.drive_pwm == 0
    braking = CoreRig(core)
    braking.spin_up()
    braking.command(Request.FULL_BRAKE)
    assert braking.state is FirmwareState.FULL_BRAKE
    braking.command(Request.RESET)                                    # RESET from an active state: IDLE
    assert braking.state is FirmwareState.IDLE and braking.out.brake_pwm == 0


def test_the_brake_duty_is_clamped_whatever_the_controller_sends(core):
    rig = CoreRig(core)
    rig.spin_up()
    clamp = rig.limits.brake_clamp_pwm
    assert clamp == 2866                                               # 0.7 x 4095 = 2866.5, rounded down
    for raw in (clamp - 1, clamp, clamp + 1, 4095):
        rig.command(Request.BRAKE, brake_raw=raw)
        assert rig.out.brake_pwm == min(raw, clamp)


def test_bad_frames_are_counted_up_to_255_and_flagged_once_per_status(core):
    rig = CoreRig(core)
    good = BRAKE_COMMAND.pack_raw((int(Request.IDLE), 1, 0, 0, 0, 0))
    for k in range(300):
        rig.frame(BRAKE_COMMAND.frame_id, (good[:3], None, bytes((good[0] ^ 1,)) + good[1:])[k % 3])
    assert rig.field("bad_frames") == 255 and rig.field("bad_since_status")
    rig.tick(10)
    rig.tick(10)
    flags = [st.fault_bad_frames for st in rig.statuses()]
    assert flags[-2:] == [1, 0] and rig.statuses()[-1].bad_frames == 255


def test_a_frame_of_any_other_id_is_counted_as_another_nodes_and_never_judged_as_a_command(core):
    rig = CoreRig(core)
    from firmware_protocol.codec import E2ESender
    from firmware_protocol.frames import BrakeCommand
    command = E2ESender(BRAKE_COMMAND).encode(BrakeCommand(Request.SPIN_UP, 1, 0.0, 1.0))  # valid, CRC and all
    for frame_id in (0x000, BRAKE_COMMAND.frame_id - 1, BRAKE_COMMAND.frame_id + 1, 0x7FF):
        assert rig.frame(frame_id, command).frames == ()
    assert rig.field("other_frames") == 4 and rig.field("bad_frames") == 0 and rig.field("rx_ok") == 0
    assert rig.state is FirmwareState.IDLE


def test_a_request_that_is_not_one_is_a_bad_frame_and_changes_nothing(core):
    rig = CoreRig(core)
    rig.command(Request.SPIN_UP, drive_raw=4095)
    for value in range(len(Request), 16):                             # 6..15 fit the 4 bits
        assert rig.command(value, brake_raw=4095).frames == ()
    assert rig.state is FirmwareState.SPIN_UP and rig.field("rx_undefined_value") == 16 - len(Request)
    assert rig.field("bad_frames") == 16 - len(Request)


def test_a_stale_command_is_refused_until_a_silence_longer_than_the_watchdog_starts_a_new_session(core):
    rig = CoreRig(core)
    rig.command(Request.RESET)
    last = rig.cycle
    rig.cycle = (last - 5) % 4096                                     # five cycles back: stale
    assert rig.command(Request.RESET).frames == () and rig.field("rx_stale") == 1
    rig.tick(WATCHDOG_US // 1000 + 1)                                 # a silence longer than the watchdog
    rig.cycle = 4095                                                  # a new controller, from cycle 0
    assert len(rig.command(Request.RESET).frames) == 1 and rig.field("rx_stale") == 1


def test_the_firmware_limits_round_so_that_each_integer_rule_holds_where_the_speed_rule_does():
    lim = FirmwareLimits.from_speeds(196.4, 30.3, 245.5, 0.7)
    assert lim.spin_up_counts == math.ceil(counts_per_window(196.4))   # at or above: rounded up
    assert lim.min_speed_counts == math.ceil(counts_per_window(30.3))  # below: rounded up
    assert lim.overspeed_counts == math.floor(counts_per_window(245.5))  # above: rounded down
    assert lim.brake_clamp_pwm == 2866 and FirmwareLimits.from_speeds(196.4, 30.3, 245.5, 1.0).brake_clamp_pwm == 4095
    reported = lim.spin_up_raw * RIG_THRESHOLDS.resolution["spin_up_speed_radps"]
    assert abs(reported - 196.4) <= THRESHOLD_TOLERANCE_RADPS
    with pytest.raises(ValueError, match="out of order"):
        FirmwareLimits.from_speeds(30.0, 40.0, 245.5, 0.7).check()


def test_a_road_change_comes_at_its_distance_into_braking():
    from rig_sim.hardware import RigHardware
    cfg = EmulatorConfig()
    hw = RigHardware(dataclasses.replace(cfg, rig=dataclasses.replace(
        cfg.rig, road="rig", road_after="compact_snow", road_change_after_m=4.0)))
    hw.physics.reset(100.0, 100.0)
    hw.set_outputs(0, 0, FirmwareState.SPIN_UP)
    hw.set_outputs(0, 0, FirmwareState.BRAKING)                        # from here, 4 m
    start = hw.physics.road_distance_m
    while hw.physics.road_distance_m - start < 3.99:
        hw.advance_to(hw.time_s + 0.001)
        assert hw.road == "rig"
    while hw.road == "rig":
        hw.advance_to(hw.time_s + 0.001)
    assert hw.physics.road_distance_m - start == pytest.approx(4.0, abs=0.02)  # one step: 100 rad/s x 0.099 m
    assert hw.physics.road.mu(0.1, 10.0) == pytest.approx(
        __import__("rig_sim.friction", fromlist=["road_curve"]).road_curve("compact_snow").mu(0.1, 10.0))


def test_standstill_is_the_counter_within_two_counts_for_the_whole_hold():
    still = Standstill()
    assert not still.update(1000) and still.anchor == 1000             # the hold starts
    for _ in range(STANDSTILL_TICKS - 1):
        assert not still.update(1000 + STANDSTILL_MAX_COUNTS)          # the dither: still standing
    assert still.update(1000 - STANDSTILL_MAX_COUNTS) and still.held_ticks == STANDSTILL_TICKS
    assert still.update(1000) and still.held_ticks == STANDSTILL_TICKS  # saturates
    assert not still.update(1000 + STANDSTILL_MAX_COUNTS + 1) and still.held_ticks == 0  # moved: starts over
    assert still.anchor == 1000 + STANDSTILL_MAX_COUNTS + 1
    still.update(0xFFFFFFFF)                                           # the counter wraps: 2 counts
    assert still.anchor == 0xFFFFFFFF and not still.update(1) and still.held_ticks == 1
    still.reset()
    assert still.anchor is None and still.held_ticks == 0
