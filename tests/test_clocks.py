"""The loop's two clocks keep one interface: realtime deadlines, or lockstep without any."""

import time

import pytest

from abs_hil.config import LOCKSTEP_REPLY_TIMEOUT_S
from abs_hil.runtime.clocks import CycleClock, LockstepClock
from firmware_protocol.contract import REPLY_DEADLINE_S


def test_lockstep_clock_never_waits_and_advances_one_cycle_at_a_time():
    clock = LockstepClock(0.001)
    assert [clock.wait() for _ in range(3)] == [0.0, 0.0, 0.0]
    assert [clock.advance() for _ in range(5)] == [0] * 5
    assert (clock.k, clock.missed_total) == (5, 0)
    assert clock.reply_deadline(12.0) == 12.0 + LOCKSTEP_REPLY_TIMEOUT_S


def test_cycle_clock_reply_deadline_is_the_contracts_after_the_cycle_start():
    clock = CycleClock(0.001, spin_s=0.0)
    clock.k = 7
    assert clock.reply_deadline(0.0) == clock.t0 + 0.007 + REPLY_DEADLINE_S


@pytest.mark.realtime
def test_cycle_clock_skips_and_counts_the_deadlines_an_overrun_missed():
    clock = CycleClock(0.001, spin_s=0.0)
    clock.wait()
    time.sleep(0.0055)  # an overrun of about five periods
    skipped = clock.advance()
    assert skipped >= 4 and clock.k == 1 + skipped and clock.missed_total == skipped
    assert clock.wait() < 0.004  # the next deadline is ahead or just passed, not about 5 ms back
