"""The slip controller: PD (7) + NFFC (12) with sliding-mode learning, tau = tau_c - tau_n (14)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from firmware_protocol.yamlconfig import check_range

from .brake_map import BrakeMap
from .learning import LearningRates, SlidingModeLearning
from .nffc import NeuroFuzzyNetwork
from .pd import PD


@dataclass(frozen=True)
class NFFCConfig:
    # Initial MFs as in the paper (Figs. 9-10), unnormalised: e first, then de/dt.
    centres_error: tuple[float, float, float] = (0.0, 0.015, 0.03)
    widths_error: tuple[float, float, float] = (0.01, 0.01, 0.01)
    centres_rate: tuple[float, float, float] = (1.0, 3.0, 7.0)
    widths_rate: tuple[float, float, float] = (2.0, 2.0, 2.0)
    error_scale: float = 0.03     # x1 = e / error_scale
    rate_scale: float = 7.0       # x2 = (de/dt) / rate_scale  [1/s]
    learning: LearningRates = field(default_factory=LearningRates)

    def __post_init__(self):
        check_range("error_scale", self.error_scale, 0.0, low_open=True)
        check_range("rate_scale", self.rate_scale, 0.0, low_open=True)
        for name in ("widths_error", "widths_rate"):
            for w in getattr(self, name):
                check_range(name, w, 0.0, low_open=True)


@dataclass(frozen=True)
class ControllerConfig:
    mode: Literal["nffc+pd", "pd"] = "nffc+pd"
    kp_nm: float = 60.0            # PD gains of (7); not published, tuned on the SIL
    kd_nms: float = 0.3
    derivative_filter_s: float = 0.002
    nffc: NFFCConfig = field(default_factory=NFFCConfig)
    brake: BrakeMap = field(default_factory=BrakeMap)

    @property
    def sliding_slope_per_s(self) -> float | None:
        """w = kP / kD of the plant's sliding line Sp = de/dt + w e, eqs. (21), (30)."""
        return self.kp_nm / self.kd_nms if self.kd_nms > 0 else None

    def __post_init__(self):
        check_range("kp_nm", self.kp_nm, 0.0)
        check_range("kd_nms", self.kd_nms, 0.0)
        check_range("derivative_filter_s", self.derivative_filter_s, 0.0)


class SlipController:
    """One update per period: slip error in, brake torque and duty out.

    Learning is held while the actuator is saturated in the direction the law would
    push it (conditional integration), so the weights do not wind up against a limit.
    """

    def __init__(self, config: ControllerConfig, period_s: float):
        self.config = config
        self.period_s = period_s
        self.pd = PD(config.kp_nm, config.kd_nms, period_s, config.derivative_filter_s)
        n = config.nffc
        self.net = NeuroFuzzyNetwork(n.centres_error, n.widths_error, n.centres_rate,
                                     n.widths_rate, n.error_scale, n.rate_scale)
        self.learning = SlidingModeLearning(n.learning, period_s)
        self.use_nffc = config.mode == "nffc+pd"
        self.max_torque_nm = config.brake.max_torque_nm
        # Outputs of the last update, for the trace and telemetry.
        self.error = 0.0
        self.error_rate = 0.0
        self.tau_c = 0.0
        self.tau_n = 0.0
        self.tau = 0.0
        self.brake_torque_nm = 0.0   # tau within the actuator's range
        self.brake_duty = 0.0
        self.learning_held = False

    def update(self, slip_ref: float, slip: float) -> float:
        """Return the brake duty for this period."""
        if not (math.isfinite(slip_ref) and math.isfinite(slip)):
            return self.brake_duty  # a corrupt sample: hold the last command
        self.error = slip_ref - slip
        tau_c = self.pd.update(self.error)
        self.error_rate = self.pd.error_rate
        tau_n = self.net.forward(self.error, self.error_rate) if self.use_nffc else 0.0
        tau = tau_c - tau_n  # (14)
        limit = self.max_torque_nm
        brake = min(max(tau, 0.0), limit)
        if self.use_nffc:
            # The law moves tau towards +sign(tau_c); skip it if that is into a limit.
            self.learning_held = (tau >= limit and tau_c > 0.0) or (tau <= 0.0 and tau_c < 0.0)
            if not self.learning_held:
                self.learning.step(self.net, tau_c)
        self.tau_c, self.tau_n, self.tau = tau_c, tau_n, tau
        self.brake_torque_nm = brake
        self.brake_duty = self.config.brake.duty(brake)
        return self.brake_duty
