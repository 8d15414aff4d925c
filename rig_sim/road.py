"""Road surface changes during a run, by time or by travelled road distance."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from firmware_protocol.yamlconfig import check_range

from .friction import ROADS, BurckhardtCurve, RigCurve, road_curve


@dataclass(frozen=True)
class RoadSegment:
    road: str
    until_s: float | None = None   # the segment ends at this run time ...
    until_m: float | None = None   # ... or after this road distance since the run started

    def __post_init__(self) -> None:
        if self.road not in ROADS:
            raise ValueError(f"road={self.road!r} unknown, allowed: {', '.join(ROADS)}")
        if self.until_s is not None and self.until_m is not None:
            raise ValueError("a road segment ends by until_s or by until_m, not both")
        for name in ("until_s", "until_m"):
            value = getattr(self, name)
            if value is not None:
                check_range(name, value, 0.0, low_open=True)


class RoadSchedule:
    """The segment in force; the last segment lasts for ever."""

    def __init__(self, segments: tuple[RoadSegment, ...],
                 curves: Callable[[str], RigCurve | BurckhardtCurve] = road_curve):
        """`curves`: a road's curve by name (a Plant's, whose rig road is its own surface)."""
        if not segments:
            raise ValueError("at least one road segment is needed")
        self.segments = segments
        self._curves = [curves(s.road) for s in segments]
        self.index = 0

    def update(self, time_s: float, distance_m: float) -> int:
        """Move on past every segment that has ended; return the index in force."""
        while self.index < len(self.segments) - 1:
            seg = self.segments[self.index]
            ended = ((seg.until_s is not None and time_s >= seg.until_s)
                     or (seg.until_m is not None and distance_m >= seg.until_m))
            if not ended:
                break
            self.index += 1
        return self.index

    @property
    def curve(self) -> RigCurve | BurckhardtCurve:
        return self._curves[self.index]

    @property
    def road(self) -> str:
        return self.segments[self.index].road
