"""ControlCycle decides every ending from its inputs, and the cycle that decides a fault
sends the safe command: a stop signal, overruns (the step of the cycle index), the time
limit, then the countdown of safe commands, after which the run is finished."""

import dataclasses
import signal

from abs_hil.config import HilConfig
from abs_hil.safety.cycle import SAFE_COMMAND, SAFE_COMMAND_CYCLES, ControlCycle
from abs_hil.safety.supervisor import FaultKind, Phase
from firmware_protocol.codec import RIG_STATUS, WHEEL_ENCODERS, E2ESender
from firmware_protocol.contract import CYCLE_COUNTER_MODULO
from firmware_protocol.frames import FirmwareState, Request, RigStatus, WheelEncoders


def cycle_of(**experiment) -> ControlCycle:
    cfg = HilConfig()
    return ControlCycle(dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, **experiment)))


def run_until_finished(cycle: ControlCycle, ks, stop_signal=lambda k: 0) -> list:
    sent = []
    for k in ks:
        sent.append(cycle.begin(k, stop_signal(k)))
        cycle.compute()
        if cycle.finished:
            return sent
    raise AssertionError("never finished")


def test_a_stop_signal_makes_the_same_cycles_command_the_safe_one():
    cycle = ControlCycle(HilConfig())
    for k in range(10):
        assert cycle.begin(k).request is Request.RESET
        cycle.compute()
    assert cycle.begin(10, signal.SIGTERM) == SAFE_COMMAND
    fault = cycle.supervisor.fault
    assert (fault.kind, fault.detail, cycle.fault_cycle) == (FaultKind.INTERRUPTED, "interrupted by SIGTERM", 10)


def test_a_signal_before_the_first_cycle_sends_only_the_safe_command():
    cycle = ControlCycle(HilConfig())
    sent = run_until_finished(cycle, range(100), lambda k: signal.SIGINT)
    assert sent == [SAFE_COMMAND] * SAFE_COMMAND_CYCLES


def test_the_time_limit_is_decided_at_the_start_of_the_first_cycle_past_it():
    cycle = cycle_of(max_duration_s=0.05)  # 50 cycles
    sent = run_until_finished(cycle, range(1000))
    assert cycle.supervisor.fault.kind is FaultKind.TIMEOUT and cycle.fault_cycle == 50
    assert cycle.supervisor.fault.detail == "the run did not reach STOPPED within 0.05 s"
    assert [c.request for c in sent[:50]] == [Request.RESET] * 50
    assert sent[50:] == [SAFE_COMMAND] * SAFE_COMMAND_CYCLES


def answered(cycle: ControlCycle, replies: E2ESender, statuses: E2ESender, k: int) -> None:
    """A rig's answer in cycle k: the WheelEncoders reply, and an IDLE RigStatus."""
    cycle.on_frame(RIG_STATUS.frame_id, statuses.encode(RigStatus(FirmwareState.IDLE, 0, 0, 0, 0, 0, 0.0, 0.0, k)))
    cycle.on_frame(WHEEL_ENCODERS.frame_id, replies.encode(WheelEncoders(k % CYCLE_COUNTER_MODULO, 0, 0, 0)))


def test_overruns_are_read_from_the_cycle_index_and_the_26th_in_a_row_is_the_fault():
    cycle = ControlCycle(HilConfig())
    replies, statuses = E2ESender(WHEEL_ENCODERS), E2ESender(RIG_STATUS)
    limit = cycle.config.safety.max_overruns
    ks = [0, *range(2, 2 * (limit + 1) + 1, 2), *range(2 * (limit + 1) + 1, 2000)]  # every step skips one
    sent = []
    for k in ks:                           # every cycle answered: the overruns are the loop's own
        sent.append(cycle.begin(k))
        answered(cycle, replies, statuses, k)
        cycle.compute()
        if cycle.finished:
            break
    assert cycle.supervisor.fault.kind is FaultKind.OVERRUN
    assert cycle.fault_cycle == ks[limit + 1]  # the (limit + 1)-th overrun in a row
    assert sent[limit + 1:] == [SAFE_COMMAND] * SAFE_COMMAND_CYCLES
    # One cycle on time between them starts the count again.
    fresh = ControlCycle(HilConfig())
    replies, statuses = E2ESender(WHEEL_ENCODERS), E2ESender(RIG_STATUS)
    for k in [0, 2, 4, 5, 7, 9]:
        fresh.begin(k)
        answered(fresh, replies, statuses, k)
        fresh.compute()
    assert fresh.supervisor.overrun_streak == 2 and fresh.supervisor.fault is None


def test_a_silent_rig_is_replies_lost_after_41_periods_however_many_cycles_the_loop_skipped():
    cycle = ControlCycle(HilConfig())
    replies, statuses = E2ESender(WHEEL_ENCODERS), E2ESender(RIG_STATUS)
    for k in range(10):
        cycle.begin(k)
        answered(cycle, replies, statuses, k)
        cycle.compute()
    # Then silence, and each cycle waits out its reply deadline and so skips the next period.
    sent = run_until_finished(cycle, range(10, 2000, 2))
    fault = cycle.supervisor.fault
    assert fault.kind is FaultKind.REPLIES_LOST and cycle.fault_cycle == 10 + 2 * 20  # periods 10-50: 41
    assert sent[-SAFE_COMMAND_CYCLES:] == [SAFE_COMMAND] * SAFE_COMMAND_CYCLES


def test_a_signal_after_a_fault_does_not_change_the_fault_and_the_countdown_goes_on():
    cycle = cycle_of(max_duration_s=0.01)
    sent = run_until_finished(cycle, range(100), lambda k: signal.SIGTERM if k == 12 else 0)
    assert cycle.supervisor.fault.kind is FaultKind.TIMEOUT and cycle.stop_signal == signal.SIGTERM
    assert sent[10:] == [SAFE_COMMAND] * SAFE_COMMAND_CYCLES


def test_an_internal_error_latches_the_fault_and_the_next_command_is_safe():
    cycle = ControlCycle(HilConfig())
    cycle.begin(0)
    cycle.fail_internal("internal error in cycle 0: ValueError: x")
    assert cycle.supervisor.phase is Phase.FAULT and cycle.command == SAFE_COMMAND
    assert cycle.supervisor.fault.detail == "internal error in cycle 0: ValueError: x"
    assert cycle.begin(1) == SAFE_COMMAND and cycle.supervisor.fault.kind is FaultKind.INTERNAL


def test_a_status_counts_as_fresh_only_in_the_cycle_it_came():
    from firmware_protocol.codec import RIG_STATUS, E2ESender
    from firmware_protocol.frames import FirmwareState, RigStatus
    cycle = ControlCycle(HilConfig())
    status = E2ESender(RIG_STATUS)
    cycle.begin(0)
    cycle.on_frame(RIG_STATUS.frame_id, status.encode(RigStatus(FirmwareState.IDLE, 0, 0, 0, 0, 0, 0.0, 0.0, 0)))
    cycle.compute()
    assert cycle.supervisor.cycles_since_status == 0
    for k in (1, 2):
        cycle.begin(k)
        cycle.compute()
    assert cycle.supervisor.cycles_since_status == 2


def test_a_duty_out_of_range_is_a_bad_duty_fault_and_never_sent():
    import math
    cycle = ControlCycle(HilConfig())
    clamp = cycle.brake_clamp
    assert cycle._duty_in_range(0.0) and cycle._duty_in_range(clamp)
    assert not any(cycle._duty_in_range(d) for d in (-1e-9, clamp + 1e-9, math.nan, math.inf))


def test_rig_timing_windows_over_the_firmware_reply_budget_are_counted_not_faulted():
    from firmware_protocol.codec import RIG_TIMING, E2ESender
    from firmware_protocol.contract import FIRMWARE_REPLY_BUDGET_US
    from firmware_protocol.frames import RigTiming
    cycle = ControlCycle(HilConfig())
    timing = E2ESender(RIG_TIMING)
    period_cycles = round(RIG_TIMING.cycle_time_s * 1000)
    worst = (FIRMWARE_REPLY_BUDGET_US - 1, FIRMWARE_REPLY_BUDGET_US, FIRMWARE_REPLY_BUDGET_US + 1, 4095, 12)
    for window, delay_us in enumerate(worst):
        for k in range(window * period_cycles, (window + 1) * period_cycles):
            cycle.begin(k)
            if k == window * period_cycles:
                cycle.on_frame(RIG_TIMING.frame_id, timing.encode(RigTiming(delay_us, delay_us, k, k)))
            cycle.compute()
    assert cycle.timing.summary()["OK"] == len(worst)
    assert cycle.firmware_windows_over_reply_budget == 2  # the budget itself is within it
    assert cycle.firmware_reply_delay_max_us == 4095
    assert cycle.supervisor.fault is None
