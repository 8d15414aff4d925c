"""Compensation of the brake actuator's first-order lag (c31: 48 ms on the maker's rig).

The controller keeps a model of the torque the brake has reached, M^ (the lag driven by
its own past commands), and sends the command that would move M^ to the wanted torque
with the faster time constant `closed_lag_s` instead: u = M^ + (tau - M^) T / Tc, clamped
to what the brake can do. Where the command is not clamped, the brake then follows the
controller about T / Tc times faster; the paper's law ignores this lag.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_protocol.yamlconfig import check_range


@dataclass(frozen=True)
class LagCompensation:
    actuator_lag_s: float = 0.0    # T: the brake's lag (0: no compensation)
    closed_lag_s: float = 0.010    # Tc: the lag the compensated brake should show
    transport_periods: int = 1     # a command reaches the brake this many periods later

    def __post_init__(self) -> None:
        check_range("actuator_lag_s", self.actuator_lag_s, 0.0, 1.0)
        check_range("closed_lag_s", self.closed_lag_s, 0.0, 1.0, low_open=True)
        check_range("transport_periods", self.transport_periods, 0, 100)


MAX_SKIPPED_PERIODS = 100  # beyond the controller's give-up (40 cycles without a reply)


class LagCompensator:
    def __init__(self, config: LagCompensation, period_s: float, max_torque_nm: float):
        self.enabled = config.actuator_lag_s > 0.0
        self._gain = config.actuator_lag_s / config.closed_lag_s if self.enabled else 1.0
        self._alpha = period_s / (config.actuator_lag_s + period_s) if self.enabled else 1.0
        self._max = max_torque_nm
        self._in_flight = [0.0] * config.transport_periods
        self.model_torque_nm = 0.0   # M^: where the brake is now, by the model
        self._last_nm = 0.0

    def command(self, wanted_nm: float, periods: int = 1) -> float:
        """The torque to command this period for `wanted_nm` at the brake, `periods` after
        the last command: in the periods a late loop skipped, the firmware kept applying
        that command, and the model moves with it as the brake did."""
        if not self.enabled:
            return wanted_nm
        for _ in range(min(periods, MAX_SKIPPED_PERIODS + 1) - 1):
            self._advance(self._last_nm)
        m = self.model_torque_nm
        cmd = min(max(m + (wanted_nm - m) * self._gain, 0.0), self._max)
        self._advance(cmd)
        self._last_nm = cmd
        return cmd

    def _advance(self, command_nm: float) -> None:
        """One period: the model moves with the command that reaches the brake now."""
        self._in_flight.append(command_nm)
        arriving = self._in_flight.pop(0)
        self.model_torque_nm += self._alpha * (arriving - self.model_torque_nm)
