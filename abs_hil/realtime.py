"""The loop's clock (cf. openpilot's Ratekeeper): absolute deadlines, sleep then spin."""

from __future__ import annotations

import time


class CycleClock:
    """Absolute 1 ms deadlines: t_k = t0 + k * period, never drifting.

    wait() sleeps until spin_s before the deadline, then spins. After an overrun the
    missed deadlines are skipped and counted (as ros2_control does), not run back to back.
    """

    def __init__(self, period_s: float, spin_s: float):
        self.period_s = period_s
        self.spin_s = spin_s
        self.t0 = time.monotonic() + 0.002
        self.k = 0
        self.missed_total = 0

    def deadline(self, k: int) -> float:
        return self.t0 + k * self.period_s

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
