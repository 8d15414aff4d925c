"""The conventional controller of the scheme: PD on the slip error, eq. (7)."""

from __future__ import annotations


class PD:
    """tau_c = kP e + kD de/dt, with de/dt a first-order filtered difference.

    The filter keeps one encoder count of slip noise from becoming a torque spike; it
    also gives the NFFC its second input (x2 = de/dt).
    """

    def __init__(self, kp_nm: float, kd_nms: float, period_s: float, derivative_filter_s: float):
        self.kp_nm = kp_nm
        self.kd_nms = kd_nms
        self.period_s = period_s
        self._beta = period_s / (period_s + derivative_filter_s)
        self._prev_error: float | None = None
        self.error_rate = 0.0  # [1/s]

    def update(self, error: float, error_rate: float | None = None) -> float:
        """Return tau_c [N m] for this period's slip error; error_rate [1/s], when the
        caller has a better one than the filtered difference, is used as it is."""
        if error_rate is not None:
            self.error_rate = error_rate
        elif self._prev_error is not None:
            raw = (error - self._prev_error) / self.period_s
            self.error_rate += self._beta * (raw - self.error_rate)
        self._prev_error = error
        return self.kp_nm * error + self.kd_nms * self.error_rate  # (7)

    def reset(self) -> None:
        self._prev_error = None
        self.error_rate = 0.0
