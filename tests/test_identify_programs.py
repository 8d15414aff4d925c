"""The identification programs (abs_hil/safety/programs.py) and the supervisor's rules for them:
what each asks of the rig, the slip guard, the coast-down's end, descents, a locked wheel."""

import pytest

from abs_hil.safety.programs import COAST, GUARD_SLIP, PROGRAMS, RAMP_END_SLIP, RESUME_SLIP, Program, prbs_bits
from abs_hil.safety.supervisor import (
    LOCKED_SLIP,
    STANDSTILL_COUNTS,
    STANDSTILL_CYCLES,
    FaultKind,
    Limits,
    Phase,
    Supervisor,
)
from firmware_protocol.frames import FirmwareState, Request
from firmware_protocol.identification import EXPERIMENTS

LIMITS = Limits(min_speed_mps=3.0, overspeed_mps=23.6, max_missed_replies=40, max_overruns=25,
                status_timeout_cycles=100, max_lock_cycles=300)


def test_every_experiment_has_a_program_and_every_program_stays_below_full_duty_while_braking():
    assert tuple(PROGRAMS) == EXPERIMENTS
    for spec in PROGRAMS.values():
        program = Program(spec)
        duties = [program.brake_duty(k * 0.001, 0.02, 0) for k in range(3000)]
        assert all(d is COAST for d in duties) if spec.brake == "coast" else all(0.0 <= d <= 1.0 for d in duties)


def test_the_prbs_is_a_maximum_length_sequence_and_each_descent_starts_it_elsewhere():
    bits = prbs_bits(1)
    assert len(bits) == 127 and sum(bits) == 64  # 2^7 - 1 bits, 2^6 ones
    assert len({bits[i:] + bits[:i] for i in range(127)}) == 127  # no shorter period
    assert prbs_bits(2) != bits


def test_the_spin_up_program_steps_its_drive_duty_then_drives_full():
    program = Program(PROGRAMS["spin_up"])
    steps = PROGRAMS["spin_up"].drive_steps
    assert [program.drive_duty(t, 1.0) for t in (0.0, 2.99, 3.0, 4.99, 5.0, 6.49, 6.5, 30.0)] == \
        [steps[0][0], steps[0][0], steps[1][0], steps[1][0], steps[2][0], steps[2][0], 1.0, 1.0]


@pytest.mark.parametrize("name, guard", [("brake_steps", GUARD_SLIP), ("brake_ramps", RAMP_END_SLIP)])
def test_the_slip_guard_releases_the_brake_until_the_wheel_has_spun_back_up(name, guard):
    program = Program(PROGRAMS[name])
    assert program.brake_duty(0.1, guard - 0.01, 0) > 0.0
    assert program.brake_duty(0.2, guard + 0.01, 0) == 0.0
    assert program.brake_duty(0.3, RESUME_SLIP + 0.01, 0) == 0.0  # still above the resume slip
    assert program.brake_duty(0.4, RESUME_SLIP - 0.01, 0) > 0.0


def test_a_ramp_starts_again_from_its_first_duty_after_each_release():
    spec = PROGRAMS["brake_ramps"]
    program = Program(spec)
    assert program.brake_duty(1.0, 0.1, 0) == pytest.approx(spec.ramp_from + spec.ramp_per_s * 1.0)
    program.brake_duty(1.1, RAMP_END_SLIP + 0.05, 0)
    assert program.brake_duty(1.5, 0.0, 0) == pytest.approx(spec.ramp_from)


BITS = 14  # the WheelEncoders counters' width


def coast_down(sup, counts, k0=0):
    """Feed (wheel_count, road_count) replies, one a cycle, from cycle k0."""
    for k, (wheel, road) in enumerate(counts, k0):
        sup.note_reply(True)
        sup.note_counts(wheel, road, BITS)
        sup.step(k, 0.0, FirmwareState.IDLE, True, True)
    return sup


def braking_supervisor(descents=1):
    sup = Supervisor(LIMITS, descents=descents)
    sup.note_reply(True)
    sup.step(0, 0.0, FirmwareState.IDLE, True, True)   # connected: RESTART -> SPIN_UP
    sup.step(1, 20.0, FirmwareState.BRAKING, True, True)
    assert sup.phase is Phase.ABS
    return sup


def test_a_coast_down_ends_once_neither_counter_has_moved_for_half_a_second():
    sup = braking_supervisor()
    sup.coast()
    assert sup.phase is Phase.COAST
    turning = [(k // 10, k // 20) for k in range(1000)]  # 100 and 50 counts a second
    rest = (200, 100)  # where they stop: the hold begins with the first reply there
    coast_down(sup, turning + [rest] * (STANDSTILL_CYCLES - 1), 2)
    assert sup.phase is Phase.COAST  # one cycle short
    coast_down(sup, [rest], 2000)
    assert sup.phase is Phase.STOPPED and sup.runs_completed == 1


def test_a_one_count_dither_at_rest_still_ends_the_coast_down_across_the_counters_wrap():
    sup = braking_supervisor()
    sup.coast()
    top = (1 << BITS) - 1  # the counters stand at their wrap: 0 and top are one count apart
    dither = [((0, top, 1)[k % 3], (top, 1, 0)[k % 2]) for k in range(STANDSTILL_CYCLES + 1)]
    coast_down(sup, dither, 2)
    assert sup.phase is Phase.STOPPED


def test_a_slow_creep_beyond_the_dither_keeps_the_coast_down_going():
    sup = braking_supervisor()
    sup.coast()
    creep = [(k // 100, 0) for k in range(5 * STANDSTILL_CYCLES)]  # 10 counts a second
    assert (STANDSTILL_CYCLES // 100) > STANDSTILL_COUNTS  # it moves more than the dither within a hold
    coast_down(sup, creep, 2)
    assert sup.phase is Phase.COAST


def test_the_run_starts_over_until_its_descents_are_done():
    sup = braking_supervisor(descents=2)
    sup.coast()
    coast_down(sup, [(7, 7)] * (STANDSTILL_CYCLES - 1), 2)
    assert sup.phase is Phase.COAST
    # The rig is IDLE after a coast-down: the next spin-up is asked for in the same cycle.
    sup.note_counts(7, 7, BITS)
    assert sup.step(600, 0.0, FirmwareState.IDLE, True, True) is Request.SPIN_UP
    assert sup.phase is Phase.SPIN_UP and sup.runs_completed == 1


def test_a_wheel_that_stays_locked_with_the_brake_released_is_a_fault():
    sup = braking_supervisor()
    for _ in range(LIMITS.max_lock_cycles):
        sup.note_slip(LOCKED_SLIP + 0.01)
    assert sup.phase is Phase.ABS
    sup.note_slip(LOCKED_SLIP + 0.01)
    assert sup.phase is Phase.FAULT and sup.fault.kind is FaultKind.WHEEL_LOCK


def test_a_lock_that_lets_go_in_time_is_no_fault():
    sup = braking_supervisor()
    for k in range(5 * LIMITS.max_lock_cycles):
        sup.note_slip(1.0 if k % LIMITS.max_lock_cycles else 0.2)
    assert sup.phase is Phase.ABS


# The supervisor's identification guards at their boundaries (make mutation's selection:
# each assertion pins one comparison, sign or index of abs_hil/safety/supervisor.py).

def test_only_a_slip_beyond_locked_counts_as_locked_and_only_while_braking():
    sup = braking_supervisor()
    for _ in range(2 * LIMITS.max_lock_cycles):
        sup.note_slip(LOCKED_SLIP)  # at the boundary: not locked
    assert sup.phase is Phase.ABS and sup.lock_streak == 0
    sup.note_slip(LOCKED_SLIP + 1e-9)
    sup.note_slip(LOCKED_SLIP + 1e-9)
    assert sup.lock_streak == 2  # one a cycle
    sup.note_slip(0.5)
    assert sup.lock_streak == 0  # a wheel that turns again starts the count over
    spinning = Supervisor(LIMITS)
    for _ in range(2 * LIMITS.max_lock_cycles):
        spinning.note_slip(1.0)  # not braking (RESTART): a slip there is no lock
    assert spinning.lock_streak == 0 and spinning.fault is None


def test_the_wheel_lock_fault_says_how_long_and_what_to_check_and_is_off_without_a_limit():
    sup = braking_supervisor()
    for _ in range(LIMITS.max_lock_cycles + 1):
        sup.note_slip(1.0)
    assert sup.fault.kind is FaultKind.WHEEL_LOCK
    assert f"for {LIMITS.max_lock_cycles + 1} ms" in sup.fault.detail and "check the brake" in sup.fault.detail
    assert f"slip above {LOCKED_SLIP:g}" in sup.fault.detail
    import dataclasses
    off = Supervisor(dataclasses.replace(LIMITS, max_lock_cycles=0))
    off.note_reply(True)
    off.step(0, 0.0, FirmwareState.IDLE, True, True)
    off.step(1, 20.0, FirmwareState.BRAKING, True, True)
    for _ in range(5000):
        off.note_slip(1.0)
    assert off.phase is Phase.ABS and off.fault is None


def test_a_coast_is_asked_only_while_braking_and_starts_its_hold_afresh():
    sup = Supervisor(LIMITS)
    sup.coast()
    assert sup.phase is Phase.RESTART  # not braking: nothing to coast from
    sup = braking_supervisor()
    sup.standstill_streak = 7
    sup._hold_counts = (1, 1)
    sup.coast()
    assert sup.phase is Phase.COAST and sup.standstill_streak == 0 and sup._hold_counts is None
    sup.coast()  # again: already coasting, nothing changes
    assert sup.phase is Phase.COAST


def test_the_counters_are_watched_only_in_a_coast_and_a_move_of_the_dither_is_no_move():
    sup = braking_supervisor()
    sup.note_counts(100, 100, BITS)  # braking, not coasting: not watched
    assert sup._hold_counts is None
    sup.coast()
    sup.note_counts(100, 200, BITS)
    assert sup._hold_counts == (100, 200)
    sup.standstill_streak = 9
    for wheel, road in ((100 + STANDSTILL_COUNTS, 200), (100, 200 - STANDSTILL_COUNTS),
                        (100 - STANDSTILL_COUNTS, 200 + STANDSTILL_COUNTS)):
        sup.note_counts(wheel, road, BITS)  # within the dither, either way, either counter
        assert sup._hold_counts == (100, 200) and sup.standstill_streak == 9
    sup.note_counts(100, 200 + STANDSTILL_COUNTS + 1, BITS)  # the road wheel alone moved beyond it
    assert sup._hold_counts == (100, 200 + STANDSTILL_COUNTS + 1) and sup.standstill_streak == 0
    sup.standstill_streak = 9
    sup.note_counts(100 - STANDSTILL_COUNTS - 1, 200 + STANDSTILL_COUNTS + 1, BITS)  # the upper wheel, backwards
    assert sup._hold_counts == (100 - STANDSTILL_COUNTS - 1, 200 + STANDSTILL_COUNTS + 1)
    assert sup.standstill_streak == 0


def test_a_coast_counts_its_hold_only_once_the_counters_have_been_seen():
    sup = braking_supervisor()
    sup.coast()
    for k in range(3):
        sup.step(2 + k, 0.0, FirmwareState.IDLE, True, True)
    assert sup.standstill_streak == 0  # no counts yet: no hold
    sup.note_counts(5, 5, BITS)
    sup.step(5, 0.0, FirmwareState.IDLE, True, True)
    assert sup.standstill_streak == 1


def test_the_spin_up_and_the_brake_are_timed_from_the_cycles_they_began():
    sup = Supervisor(LIMITS)
    assert sup.seconds_spinning_up(500, 0.001) == 0.0 and sup.seconds_braking(500, 0.001) == 0.0
    sup.note_reply(True)
    sup.step(10, 0.0, FirmwareState.IDLE, True, True)  # connected and IDLE: SPIN_UP from cycle 10
    assert sup.phase is Phase.SPIN_UP and sup.spin_up_start_cycle == 10
    assert sup.seconds_spinning_up(260, 0.001) == pytest.approx(0.25)
    assert sup.seconds_spinning_up(260, 0.002) == pytest.approx(0.5)
    sup.step(300, 20.0, FirmwareState.BRAKING, True, True)
    assert sup.seconds_braking(450, 0.001) == pytest.approx(0.15)
