"""The SIL config file (configs/paper_sim.yaml, configs/rig_sim.yaml)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

from abs_hil.config import Expectations
from abs_hil.control.controller import ControllerConfig
from abs_hil.control.estimator import EstimatorConfig
from abs_hil.control.reference import ReferenceSlipTable
from firmware_protocol.yamlconfig import check_range, load_with_sets
from rig_sim.plant import check_params
from rig_sim.road import RoadSegment


@dataclass(frozen=True)
class PlantConfig:
    params: str = "manual"
    substeps: int = 1             # RK4 steps per period; 1 matches 10 (tests/test_sil.py)
    duty_clamp: float = 1.0        # 0.7 would be the real rig's driver
    quantise_duty: bool = True
    dead_time_ms: int = 0

    def __post_init__(self) -> None:
        check_params(self.params)
        check_range("substeps", self.substeps, 1, 1000)
        check_range("duty_clamp", self.duty_clamp, 0.0, 1.0)
        check_range("dead_time_ms", self.dead_time_ms, 0, 1000)


@dataclass(frozen=True)
class ScenarioConfig:
    roads: tuple[RoadSegment, ...]
    initial_speed_mps: float = 20.0
    duration_s: float = 0.75           # the ABS part the metrics are taken over
    run_to_standstill: bool = True     # then brake on to a stop for the stop distance
    abs_min_speed_mps: float = 3.0     # below it: no ABS, maximum brake (paper §3.2)
    max_time_s: float = 30.0

    def __post_init__(self) -> None:
        if not self.roads:
            raise ValueError("roads: at least one road segment is needed")
        check_range("initial_speed_mps", self.initial_speed_mps, 0.0, 100.0, low_open=True)
        check_range("duration_s", self.duration_s, 0.0, self.max_time_s, low_open=True)
        check_range("abs_min_speed_mps", self.abs_min_speed_mps, 0.0, self.initial_speed_mps)


@dataclass(frozen=True)
class SilConfig:
    scenario: ScenarioConfig
    reference_slip: dict[str, tuple[tuple[float, float], ...]]
    # paper: torque applied directly, exact speeds. rig: actuator, encoders, PWM, 1-cycle delay.
    fidelity: Literal["paper", "rig"] = "paper"
    period_s: float = 0.001
    plant: PlantConfig = field(default_factory=PlantConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    expect: Expectations = field(default_factory=Expectations)  # the run's pass or fail (analysis/verdict.py)

    def __post_init__(self) -> None:
        check_range("period_s", self.period_s, 1e-5, 0.1)
        missing = sorted({s.road for s in self.scenario.roads} - set(self.reference_slip))
        if missing:
            raise ValueError(f"reference_slip has no table for road {missing[0]!r}, "
                             f"tables given: {', '.join(sorted(self.reference_slip)) or 'none'}")
        for road, points in self.reference_slip.items():
            try:
                ReferenceSlipTable(points)
            except ValueError as exc:
                raise ValueError(f"reference_slip.{road}: {exc}") from None

    def reference_tables(self) -> dict[str, ReferenceSlipTable]:
        return reference_tables(self.reference_slip.items())


def reference_tables(reference_slip: Iterable[tuple[str, tuple[tuple[float, float], ...]]],
                     ) -> dict[str, ReferenceSlipTable]:
    """(road, points) pairs -> each road's reference table."""
    return {road: ReferenceSlipTable(points) for road, points in reference_slip}


def load(path: str) -> SilConfig:
    return load_with_sets(SilConfig, path)
