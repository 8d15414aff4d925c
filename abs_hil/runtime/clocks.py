"""The loop's clocks (cf. openpilot's Ratekeeper), one interface for both:

- `CycleClock`: realtime, absolute 1 ms deadlines, sleep then spin;
- `LockstepClock`: the next cycle as soon as this one is done, never waiting; the rig
  side (lockstep emulator) advances by the cycle counter, so a run repeats exactly.
"""

from __future__ import annotations

import time

from abs_hil.config import LOCKSTEP_REPLY_TIMEOUT_S
from firmware_protocol.contract import REPLY_DEADLINE_S


class CycleClock:
    """Absolute 1 ms deadlines: t_k = t0 + k * period, never drifting.

    wait() sleeps until spin_s before the deadline, then spins. After an overrun the
    missed deadlines are skipped and counted (as ros2_control does), not run back to back.
    """

    discards_late_replies = True   # a reply read after its deadline is not used

    def __init__(self, period_s: float, spin_s: float):
        self.period_s = period_s
        self.spin_s = spin_s
        self.t0 = time.monotonic() + 0.002
        self.t0_unix_s = time.time() - time.monotonic() + self.t0  # for matching with other clocks' records
        self.k = 0
        self.missed_total = 0

    def reply_deadline(self, t_sent: float) -> float:
        """When this cycle stops waiting for its reply (monotonic clock)."""
        return self.t0 + self.k * self.period_s + REPLY_DEADLINE_S

    def wait(self) -> float:
        """Block until cycle k's deadline; return the wake lateness [s]."""
        deadline = self.t0 + self.k * self.period_s
        clock, sleep, spin = time.monotonic, time.sleep, self.spin_s
        while True:
            remaining = deadline - clock()
            if remaining <= 0.0:
                return -remaining
            if remaining > spin:
                sleep(remaining - spin)

    def advance(self) -> int:
        """Move to the next deadline still ahead; return how many were skipped."""
        next_k = self.k + 1
        behind = int((time.monotonic() - self.t0) / self.period_s) + 1
        skipped = max(behind - next_k, 0)
        self.k = next_k + skipped
        self.missed_total += skipped
        return skipped


class LockstepClock:
    """CycleClock's interface without the wall clock: no wait, no deadline missed."""

    discards_late_replies = False  # no wall-clock time: a reply read at all is in time
    t0_unix_s = None

    def __init__(self, period_s: float, reply_timeout_s: float = LOCKSTEP_REPLY_TIMEOUT_S):
        self.period_s = period_s
        self.reply_timeout_s = reply_timeout_s
        self.k = 0
        self.missed_total = 0

    def wait(self) -> float:
        return 0.0

    def reply_deadline(self, t_sent: float) -> float:
        return t_sent + self.reply_timeout_s

    def advance(self) -> int:
        self.k += 1
        return 0
