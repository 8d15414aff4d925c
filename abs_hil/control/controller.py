"""The slip controller: PD (7) + NFFC (12) with sliding-mode learning, tau = tau_c - tau_n (14).

Baselines in the same place, so that every mode runs through the same loop, limits and
trace: PD alone, a PID with anti-windup (its integral in the NFFC's place, tau_n = -I),
and the maker's bang-bang relay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, get_args

from abs_hil.control.brake_map import BrakeMap
from abs_hil.control.lag import LagCompensation, LagCompensator
from abs_hil.control.learning import LearningRates, SlidingModeLearning
from abs_hil.control.nffc import NeuroFuzzyNetwork
from abs_hil.control.pd import PD
from abs_hil.control.relay import SlipRelay
from firmware_protocol.yamlconfig import check_range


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

    def __post_init__(self) -> None:
        check_range("error_scale", self.error_scale, 0.0, low_open=True)
        check_range("rate_scale", self.rate_scale, 0.0, low_open=True)
        for name in ("widths_error", "widths_rate"):
            for w in getattr(self, name):
                check_range(name, w, 0.0, low_open=True)


@dataclass(frozen=True)
class PIDConfig:
    """The PID baseline's own gains (swept like the NFFC's: docs/model.md)."""
    kp_nm: float = 120.0
    ki_nm_per_s: float = 1200.0    # [N m per unit slip error per s]
    kd_nms: float = 0.2

    def __post_init__(self) -> None:
        for name in ("kp_nm", "ki_nm_per_s", "kd_nms"):
            check_range(name, getattr(self, name), 0.0)


ControllerMode = Literal["nffc+pd", "pd", "pid", "relay"]
CONTROLLER_MODES: tuple[str, ...] = get_args(ControllerMode)


@dataclass(frozen=True)
class ControllerConfig:
    mode: ControllerMode = "nffc+pd"
    kp_nm: float = 60.0            # PD gains of (7); not published, tuned on the SIL
    kd_nms: float = 0.3
    derivative_filter_s: float = 0.002
    pid: PIDConfig = field(default_factory=PIDConfig)   # mode pid only
    relay_band: float = 0.005      # mode relay only: hysteresis band of slip around the reference
    # de/dt: the PD's filtered difference of e, or -d(slip)/dt from the speed estimator's
    # accelerations (rig fidelity and HIL; less encoder noise in kD de/dt and in the NFFC's x2)
    error_rate_from: Literal["difference", "estimator"] = "difference"
    # > 0: the error is scaled by road speed / this [m/s] (a slip-velocity error): the
    # wheel's response to torque and the encoders' slip noise both grow as 1 / speed, so
    # unscaled gains that suit 70 km/h shake the brake near the 3 m/s end of ABS.
    error_speed_scale_mps: float = 0.0
    nffc: NFFCConfig = field(default_factory=NFFCConfig)
    brake: BrakeMap = field(default_factory=BrakeMap)
    lag_compensation: LagCompensation = field(default_factory=LagCompensation)

    @property
    def sliding_slope_per_s(self) -> float | None:
        """w = kP / kD of the plant's sliding line Sp = de/dt + w e, eqs. (21), (30)."""
        return self.kp_nm / self.kd_nms if self.kd_nms > 0 else None

    def __post_init__(self) -> None:
        check_range("kp_nm", self.kp_nm, 0.0)
        check_range("kd_nms", self.kd_nms, 0.0)
        check_range("derivative_filter_s", self.derivative_filter_s, 0.0)
        check_range("relay_band", self.relay_band, 0.0, 0.5)


class SlipController:
    """One update per period: slip error in, brake torque and duty out.

    Learning is held while the actuator is saturated in the direction the law would
    push it (conditional integration), so the weights do not wind up against a limit.
    """

    def __init__(self, config: ControllerConfig, period_s: float):
        self.config = config
        self.period_s = period_s
        kp, kd = (config.pid.kp_nm, config.pid.kd_nms) if config.mode == "pid" else (config.kp_nm, config.kd_nms)
        self.pd = PD(kp, kd, period_s, config.derivative_filter_s)
        n = config.nffc
        self.net = NeuroFuzzyNetwork(n.centres_error, n.widths_error, n.centres_rate,
                                     n.widths_rate, n.error_scale, n.rate_scale)
        self.learning = SlidingModeLearning(n.learning, period_s)
        self.use_nffc = config.mode == "nffc+pd"
        self.max_torque_nm = config.brake.max_torque_nm
        self.relay = SlipRelay(config.relay_band, self.max_torque_nm) if config.mode == "relay" else None
        self.ki = config.pid.ki_nm_per_s if config.mode == "pid" else 0.0
        self.integral_nm = 0.0
        self.rate_from_estimator = config.error_rate_from == "estimator"
        self.speed_scale_mps = config.error_speed_scale_mps
        self.lag = LagCompensator(config.lag_compensation, period_s, self.max_torque_nm)
        # Outputs of the last update, for the trace and telemetry.
        self.error = 0.0
        self.error_rate = 0.0
        self.tau_c = 0.0
        self.tau_n = 0.0
        self.tau = 0.0
        self.brake_torque_nm = 0.0   # tau within the actuator's range
        self.brake_duty = 0.0
        self.learning_held = False

    def update(self, slip_ref: float, slip: float, slip_rate: float | None = None,
               road_speed_mps: float | None = None, periods: int = 1) -> float:
        """Return the brake duty for this period. slip_rate [1/s]: the estimator's, used for
        de/dt (the reference is piecewise constant) when the config asks for it. periods:
        since the last update (a realtime loop held off its CPU skips cycles)."""
        if not (math.isfinite(slip_ref) and math.isfinite(slip)):
            return self.brake_duty  # a corrupt sample: hold the last command
        scale = 1.0
        if self.speed_scale_mps and road_speed_mps is not None:
            scale = min(max(road_speed_mps / self.speed_scale_mps, 0.0), 1.0)
        self.error = (slip_ref - slip) * scale
        rate = (-slip_rate * scale
                if self.rate_from_estimator and slip_rate is not None and math.isfinite(slip_rate) else None)
        tau_c = self.pd.update(self.error, rate)
        self.error_rate = self.pd.error_rate
        if self.relay is not None:
            tau_c, tau_n = 0.0, -self.relay.update(self.error)
        elif self.use_nffc:
            tau_n = self.net.forward(self.error, self.error_rate)
        else:
            tau_n = -self.integral_nm
        tau = tau_c - tau_n  # (14)
        limit = self.max_torque_nm
        brake = min(max(tau, 0.0), limit)
        if self.ki:
            # Anti-windup: the integral stops while the brake is at a limit it would push past.
            if not ((tau >= limit and self.error > 0.0) or (tau <= 0.0 and self.error < 0.0)):
                self.integral_nm += self.ki * self.error * self.period_s
        if self.use_nffc:
            # The law moves tau towards +sign(tau_c); skip it if that is into a limit.
            self.learning_held = (tau >= limit and tau_c > 0.0) or (tau <= 0.0 and tau_c < 0.0)
            if not self.learning_held:
                self.learning.step(self.net, tau_c)
        self.tau_c, self.tau_n, self.tau = tau_c, tau_n, tau
        self.brake_torque_nm = brake = self.lag.command(brake, periods)
        self.brake_duty = self.config.brake.duty(brake)
        return self.brake_duty


def departures_from_paper(config: ControllerConfig) -> list[str]:
    """What this configuration changes around the paper's controller (its law and network
    stay the paper's); summary.json lists it, docs/model.md says why."""
    paper = ControllerConfig()
    out = []
    if config.mode != "nffc+pd":
        out.append(f"baseline {config.mode}, not the paper's NFFC+PD")
    lag = config.lag_compensation
    if lag.actuator_lag_s > 0.0:
        out.append(f"brake lag compensated: {lag.actuator_lag_s * 1000:g} ms made to act as "
                   f"{lag.closed_lag_s * 1000:g} ms (abs_hil/control/lag.py)")
    if config.error_rate_from == "estimator":
        out.append("de/dt from the speed estimator's accelerations, not a difference of e")
    if config.error_speed_scale_mps > 0.0:
        out.append(f"slip-velocity error: e scaled by road speed / {config.error_speed_scale_mps:g} m/s")
    if config.nffc.widths_error != paper.nffc.widths_error:
        out.append(f"error MF widths {list(config.nffc.widths_error)} (paper {list(paper.nffc.widths_error)})")
    if config.nffc.learning.delta != paper.nffc.learning.delta:
        out.append(f"boundary layer delta of (33) {config.nffc.learning.delta:g} N m (paper "
                   f"{paper.nffc.learning.delta:g})")
    return out
