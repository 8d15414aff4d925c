"""The neuro-fuzzy feedback controller: 2 inputs, 3 Gaussian MFs each, 9 zero-order TSK rules.

Eqs. (8)-(13). Works on normalised inputs so that one learning step suits both; the
scales turn the paper's unnormalised MF parameters into normalised ones and back.
Plain floats, not numpy: at 3 x 3 the interpreter beats array dispatch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


class NeuroFuzzyNetwork:
    def __init__(self, centres_a: Sequence[float], widths_a: Sequence[float], centres_b: Sequence[float],
                 widths_b: Sequence[float], error_scale: float, rate_scale: float):
        # A: MFs of x1 = e / error_scale; B: MFs of x2 = (de/dt) / rate_scale.
        self.error_scale = error_scale
        self.rate_scale = rate_scale
        self.ca = [c / error_scale for c in centres_a]
        self.sa = [s / error_scale for s in widths_a]
        self.cb = [c / rate_scale for c in centres_b]
        self.sb = [s / rate_scale for s in widths_b]
        self.f = [0.0] * (len(self.ca) * len(self.cb))  # consequents f_ij, row-major
        n = len(self.f)
        self.wbar = [1.0 / n] * n   # normalised rule strengths of the last forward pass
        self.x1 = 0.0
        self.x2 = 0.0

    def forward(self, error: float, error_rate: float) -> float:
        """tau_n [N m] for the slip error and its rate, eq. (12)."""
        x1 = error / self.error_scale
        x2 = error_rate / self.rate_scale
        self.x1, self.x2 = x1, x2
        mu_a = [math.exp(-((x1 - c) / s) ** 2) for c, s in zip(self.ca, self.sa, strict=True)]  # (9)
        mu_b = [math.exp(-((x2 - c) / s) ** 2) for c, s in zip(self.cb, self.sb, strict=True)]
        w = [a * b for a in mu_a for b in mu_b]  # (8), (10)
        total = sum(w)
        wbar = self.wbar
        if total > 1e-300:
            for k, wk in enumerate(w):
                wbar[k] = wk / total  # (13)
        else:
            # Inputs far outside every MF: no rule fires; share equally rather than divide by 0.
            n = len(wbar)
            for k in range(n):
                wbar[k] = 1.0 / n
        return sum(wb * fk for wb, fk in zip(wbar, self.f, strict=True))  # (12)

    def mf_params(self) -> tuple[list[float], list[float]]:
        """Unnormalised (centres, widths): e's three, then de/dt's three, as in Figs. 9-10."""
        es, rs = self.error_scale, self.rate_scale
        centres = [c * es for c in self.ca] + [c * rs for c in self.cb]
        widths = [s * es for s in self.sa] + [s * rs for s in self.sb]
        return centres, widths
