"""Sliding-mode incremental learning of the NFFC parameters (Theorem 1), at the sample time.

The learning error is the PD output tau_c, eq. (20): the laws drive it to zero, so the
NFFC takes over from the PD.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from abs_hil.control.nffc import NeuroFuzzyNetwork


def smooth_sign(tau_c: float, delta: float) -> float:
    """sign(tau_c) replaced by tau_c / (|tau_c| + delta) against chattering, eq. (33)."""
    return tau_c / (abs(tau_c) + delta)


@dataclass(frozen=True)
class LearningRates:
    law: Literal["printed", "variant"] = "printed"
    weight_rate: float = 100.0     # alpha of (26) [N m / s]
    mf_rate: float = 0.5           # alpha of (22)-(25) [normalised input units / s]
    delta: float = 0.05            # (33) [N m]
    denominator_floor: float = 0.001
    width_min: float = 0.05        # sigma kept positive [normalised units]
    weight_limit_nm: float = 20.0  # |f_ij| bound, (18)
    variant_epsilon: float = 0.001


class SlidingModeLearning:
    """One integration step of (22)-(26) as printed, or of the published variant."""

    def __init__(self, rates: LearningRates, period_s: float):
        self.rates = rates
        self.period_s = period_s
        self._prev_x1: float | None = None
        self._prev_x2 = 0.0

    def step(self, net: NeuroFuzzyNetwork, tau_c: float) -> None:
        r = self.rates
        sgn = smooth_sign(tau_c, r.delta)
        x1, x2 = net.x1, net.x2
        if r.law == "printed":
            self._printed_mf_step(net, sgn * r.mf_rate * self.period_s)
        else:
            self._variant_mf_step(net, sgn * r.mf_rate * self.period_s)
        # (26): f_ij' = -(Wbar_ij / Wbar^T Wbar) alpha sign(tau_c)
        wbar = net.wbar
        squares = 0.0
        for w in wbar:
            squares += w * w
        floor = r.denominator_floor
        gain = sgn * r.weight_rate * self.period_s / (floor if floor > squares else squares)
        lim, low = r.weight_limit_nm, -r.weight_limit_nm
        f = net.f
        for k, w in enumerate(wbar):
            # min(max(v, -lim), lim), as the builtins order it (a NaN stays NaN)
            v = f[k] - w * gain
            v = low if low > v else v
            f[k] = lim if lim < v else v
        self._prev_x1, self._prev_x2 = x1, x2

    def _printed_mf_step(self, net: NeuroFuzzyNetwork, step: float) -> None:
        # (22)-(25) with s = x - c: c' = sigma' = -(s_i / s^T s) alpha sign(tau_c)
        floor, width_min = self.rates.denominator_floor, self.rates.width_min
        for centres, widths, x in ((net.ca, net.sa, net.x1), (net.cb, net.sb, net.x2)):
            s0, s1, s2 = x - centres[0], x - centres[1], x - centres[2]
            squares = 0.0 + s0 * s0 + s1 * s1 + s2 * s2
            k = step / (floor if floor > squares else squares)
            for i, si in enumerate((s0, s1, s2)):
                centres[i] -= si * k
                v = widths[i] - si * k
                widths[i] = width_min if width_min > v else v

    def _variant_mf_step(self, net: NeuroFuzzyNetwork, step: float) -> None:
        # c' = x', sigma' = -sigma^3 / ((x - c)^2 + eps) alpha sign(tau_c)
        if self._prev_x1 is None:
            dx1 = dx2 = 0.0
        else:
            dx1, dx2 = net.x1 - self._prev_x1, net.x2 - self._prev_x2
        eps = self.rates.variant_epsilon
        for centres, widths, x, dx in ((net.ca, net.sa, net.x1, dx1), (net.cb, net.sb, net.x2, dx2)):
            for i, c in enumerate(centres):
                sigma = widths[i]
                widths[i] = max(sigma - sigma ** 3 / ((x - c) ** 2 + eps) * step, self.rates.width_min)
                centres[i] = c + dx
