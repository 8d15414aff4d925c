"""Reference slip from a speed-indexed table per road: the paper's pseudo-static curve."""

from __future__ import annotations

import bisect


class ReferenceSlipTable:
    """Linear interpolation in road speed, held constant beyond the table's ends."""

    def __init__(self, points: tuple[tuple[float, float], ...]):
        if not points:
            raise ValueError("a reference slip table needs at least one (speed_mps, slip) point")
        speeds = [p[0] for p in points]
        if any(b <= a for a, b in zip(speeds, speeds[1:], strict=False)):
            raise ValueError("reference slip table speeds must be strictly increasing")
        if any(not 0.0 < p[1] < 1.0 for p in points):
            raise ValueError("reference slip values must lie in (0, 1)")
        self._speeds = speeds
        self._slips = [p[1] for p in points]

    def slip_ref(self, road_speed_mps: float) -> float:
        s, y = self._speeds, self._slips
        if road_speed_mps <= s[0]:
            return y[0]
        if road_speed_mps >= s[-1]:
            return y[-1]
        i = bisect.bisect_right(s, road_speed_mps)
        t = (road_speed_mps - s[i - 1]) / (s[i] - s[i - 1])
        return y[i - 1] + t * (y[i] - y[i - 1])
