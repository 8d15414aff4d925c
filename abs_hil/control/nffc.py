"""The neuro-fuzzy feedback controller: 2 inputs, 3 Gaussian MFs each, 9 zero-order TSK rules.

Eqs. (8)-(13). Works on normalised inputs so that one learning step suits both; the
scales turn the paper's unnormalised MF parameters into normalised ones and back.
Plain floats, not numpy: at 3 x 3 the interpreter beats array dispatch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

RULES_PER_INPUT = 3  # MFs per input
RULES = RULES_PER_INPUT * RULES_PER_INPUT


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
        if not len(self.ca) == len(self.cb) == RULES_PER_INPUT:
            raise ValueError(f"the network has {RULES_PER_INPUT} MFs per input, got {len(self.ca)} and {len(self.cb)}")
        self.f = [0.0] * (len(self.ca) * len(self.cb))  # consequents f_ij, row-major
        n = len(self.f)
        self.wbar = [1.0 / n] * n   # normalised rule strengths of the last forward pass
        self.x1 = 0.0
        self.x2 = 0.0

    def forward(self, error: float, error_rate: float) -> float:
        """tau_n [N m] for the slip error and its rate, eq. (12).

        Written out for the 3 x 3 rules, in the order of the plain form (a list per layer,
        sums left to right; tests/test_nffc_fast.py keeps that form and checks the two equal
        bit for bit): this runs in every braking cycle of the 1 ms loop, where comprehensions,
        zip and sum cost more than the arithmetic.
        """
        x1 = error / self.error_scale
        x2 = error_rate / self.rate_scale
        self.x1, self.x2 = x1, x2
        exp = math.exp
        ca, sa, cb, sb = self.ca, self.sa, self.cb, self.sb
        a0 = exp(-((x1 - ca[0]) / sa[0]) ** 2)  # (9)
        a1 = exp(-((x1 - ca[1]) / sa[1]) ** 2)
        a2 = exp(-((x1 - ca[2]) / sa[2]) ** 2)
        b0 = exp(-((x2 - cb[0]) / sb[0]) ** 2)
        b1 = exp(-((x2 - cb[1]) / sb[1]) ** 2)
        b2 = exp(-((x2 - cb[2]) / sb[2]) ** 2)
        w0, w1, w2 = a0 * b0, a0 * b1, a0 * b2  # (8), (10)
        w3, w4, w5 = a1 * b0, a1 * b1, a1 * b2
        w6, w7, w8 = a2 * b0, a2 * b1, a2 * b2
        total = w0 + w1 + w2 + w3 + w4 + w5 + w6 + w7 + w8
        wbar = self.wbar
        if total > 1e-300:
            wbar[:] = (w0 / total, w1 / total, w2 / total, w3 / total, w4 / total, w5 / total, w6 / total,
                       w7 / total, w8 / total)  # (13)
        else:
            # Inputs far outside every MF: no rule fires; share equally rather than divide by 0.
            wbar[:] = (1.0 / RULES,) * RULES
        f = self.f
        return (0.0 + wbar[0] * f[0] + wbar[1] * f[1] + wbar[2] * f[2] + wbar[3] * f[3] + wbar[4] * f[4]
                + wbar[5] * f[5] + wbar[6] * f[6] + wbar[7] * f[7] + wbar[8] * f[8])  # (12), from 0.0 as sum()

    def mf_params(self) -> tuple[list[float], list[float]]:
        """Unnormalised (centres, widths): e's three, then de/dt's three, as in Figs. 9-10."""
        es, rs = self.error_scale, self.rate_scale
        centres = [c * es for c in self.ca] + [c * rs for c in self.cb]
        widths = [s * es for s in self.sa] + [s * rs for s in self.sb]
        return centres, widths
