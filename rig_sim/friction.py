"""Road friction curves mu(slip, speed): the rig's own surface and simulated roads."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RigCurve:
    """The rig's measured surface, paper eq. (6); no speed dependence."""

    c1: float = -0.04240011450454
    c2: float = 0.00000000029375
    c3: float = 0.03508217905067
    c4: float = 0.40662691102315
    a: float = 0.00025724985785
    p: float = 2.09945271667129

    def mu(self, slip: float, speed_mps: float = 0.0) -> float:
        lp = slip ** self.p
        return self.c4 * lp / (self.a + lp) + ((self.c3 * slip + self.c2) * slip + self.c1) * slip

    def slope(self, slip: np.ndarray) -> np.ndarray:
        """dmu/dslip at each slip (> 0)."""
        lp = slip ** self.p
        return (self.c4 * self.p * self.a * lp / slip / (self.a + lp) ** 2
                + (3.0 * self.c3 * slip + 2.0 * self.c2) * slip + self.c1)


@dataclass(frozen=True)
class BurckhardtCurve:
    """Burckhardt's surface with its speed term: mu = (c1(1-e^-c2 s) - c3 s) e^(-c4 s v)."""

    c1: float
    c2: float
    c3: float
    c4: float = 0.0  # [s/m]

    def mu(self, slip: float, speed_mps: float = 0.0) -> float:
        base = self.c1 * (1.0 - math.exp(-self.c2 * slip)) - self.c3 * slip
        if self.c4:
            base *= math.exp(-self.c4 * slip * speed_mps)
        return base


# The paper's simulated roads, as Burckhardt-form curves scaled into the rig's range
# (peak mu <= 0.45, docs/model.md): full-scale asphalt needs tens of N m, far beyond the brake.
# Coefficients were chosen so the peaks sit near the paper's Fig. 5 references (0.1, 0.2,
# 0.3) with peak mu 0.15 / 0.28 / 0.42; the speed term makes the peak slip drift slightly
# with speed, which is what the speed-indexed reference table follows.
ROADS: dict[str, RigCurve | BurckhardtCurve] = {
    "rig": RigCurve(),
    "rough_ice": BurckhardtCurve(c1=0.16, c2=45.0, c3=0.08, c4=0.005),
    "compact_snow": BurckhardtCurve(c1=0.30, c2=22.0, c3=0.081, c4=0.005),
    "dry_asphalt": BurckhardtCurve(c1=0.48, c2=12.0, c3=0.1575, c4=0.005),
    # docs/model.md's full-scale Burckhardt surfaces, for reference; most exceed the rig's brake.
    "burckhardt_dry_asphalt": BurckhardtCurve(1.2801, 23.99, 0.52),
    "burckhardt_wet_asphalt": BurckhardtCurve(0.857, 33.822, 0.347),
    "burckhardt_dry_concrete": BurckhardtCurve(1.1973, 25.168, 0.5373),
    "burckhardt_snow": BurckhardtCurve(0.1946, 94.129, 0.0646),
    "burckhardt_ice": BurckhardtCurve(0.05, 306.39, 0.0),
}


def road_curve(name: str) -> RigCurve | BurckhardtCurve:
    try:
        return ROADS[name]
    except KeyError:
        raise ValueError(f"unknown road {name!r}, allowed: {', '.join(ROADS)}") from None


def peak(curve: RigCurve | BurckhardtCurve, speed_mps: float = 0.0) -> tuple[float, float]:
    """(slip, mu) at the curve's first local maximum in slip (0, 1], to 1e-6 in slip.

    The first one, not the global one: the rig curve (6) peaks at 0.187 and then creeps
    up again towards slip 1 through its cubic term; that far edge is not a usable peak.
    """
    n, lo, hi = 4000, 1e-4, 1.0
    step = (hi - lo) / n
    values = [curve.mu(lo + i * step, speed_mps) for i in range(n + 1)]
    best = next((i for i in range(1, n) if values[i - 1] <= values[i] > values[i + 1]), n)
    a, b = lo + max(best - 1, 0) * step, lo + min(best + 1, n) * step
    g = (math.sqrt(5.0) - 1.0) / 2.0
    while b - a > 1e-7:
        c, d = b - g * (b - a), a + g * (b - a)
        if curve.mu(c, speed_mps) > curve.mu(d, speed_mps):
            b = d
        else:
            a = c
    slip = 0.5 * (a + b)
    return slip, curve.mu(slip, speed_mps)


def reference_table(curve: RigCurve | BurckhardtCurve,
                    speeds_mps: tuple[float, ...]) -> list[tuple[float, float]]:
    """The paper's pseudo-static table: peak-friction slip for each vehicle speed."""
    return [(v, round(peak(curve, v)[0], 4)) for v in speeds_mps]
