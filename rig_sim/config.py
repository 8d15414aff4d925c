"""The emulator's config file (configs/emulator.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from firmware_protocol.bus import BusConfig
from firmware_protocol.contract import (
    KMH,
    MIN_SPEED_KMH,
    OVERSPEED_TRIP_RPM,
    RPM,
    SPIN_UP_SPEED_KMH,
    FirmwareLimits,
    check_speed_thresholds,
)
from firmware_protocol.yamlconfig import check_range, load_with_sets

from .actuator import SIMULATION_DUTY_CLAMP
from .faults import FaultConfig
from .friction import ROADS
from .plant import check_params, load_plant


@dataclass(frozen=True)
class RigConfig:
    params: str = "maker"            # a published set (manual, maker) or a parameter file (rig_sim/plant.py)
    road: str = "rig"
    duty_clamp: float = SIMULATION_DUTY_CLAMP  # brake driver clamp; the real rig's: contract.RIG_DUTY_CLAMP
    dead_time_ms: int = 0            # the brake driver's extra delay, whole ticks (the firmware does not see it)
    # A road change mid-brake: after the road wheel has covered this far in BRAKING, the
    # surface becomes road_after (None: the road stays as it is).
    road_after: str | None = None
    road_change_after_m: float = 0.0

    def __post_init__(self) -> None:
        check_params(self.params)
        for name in ("road", "road_after"):
            road = getattr(self, name)
            if road is not None and road not in ROADS:
                raise ValueError(f"{name}={road!r} unknown, allowed: {', '.join(ROADS)}")
        check_range("road_change_after_m", self.road_change_after_m, 0.0)
        check_range("duty_clamp", self.duty_clamp, 0.0, 1.0)
        check_range("dead_time_ms", self.dead_time_ms, 0, 1000)


@dataclass(frozen=True)
class ThresholdConfig:
    """Road-speed thresholds of the firmware (docs/model.md; the paper's experiment §3.2)."""
    spin_up_speed_kmh: float = SPIN_UP_SPEED_KMH
    min_speed_kmh: float = MIN_SPEED_KMH
    overspeed_rpm: float = OVERSPEED_TRIP_RPM

    def __post_init__(self) -> None:
        check_speed_thresholds(self.spin_up_speed_kmh, self.min_speed_kmh)
        check_range("overspeed_rpm", self.overspeed_rpm, 0.0, 3900.0, low_open=True)

    def road_omegas_radps(self, road_radius_m: float) -> tuple[float, float, float]:
        """(spin-up, minimum, overspeed) as road-wheel angular speeds."""
        spin_up = self.spin_up_speed_kmh * KMH / road_radius_m
        minimum = self.min_speed_kmh * KMH / road_radius_m
        over = self.overspeed_rpm * RPM
        if spin_up >= over:
            raise ValueError(f"spin_up_speed_kmh={self.spin_up_speed_kmh:g} is at or above the "
                             f"overspeed trip ({over * road_radius_m / KMH:.1f} km/h)")
        return spin_up, minimum, over


FIRMWARE_DEFAULT: Literal["c", "python"] = "c"


@dataclass(frozen=True)
class EmulatorConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    # realtime: physics follows the host's monotonic clock. lockstep: one period per command.
    clock: Literal["realtime", "lockstep"] = "realtime"
    # The firmware core the emulator runs: firmware/core/abs_rig_fw.c, the code a rig runs, or
    # its Python twin (rig_sim/firmware_core.py); equal byte for byte (docs/firmware.md).
    firmware: Literal["c", "python"] = FIRMWARE_DEFAULT
    rig: RigConfig = field(default_factory=RigConfig)
    thresholds: ThresholdConfig = field(default_factory=ThresholdConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        self.limits()

    def limits(self) -> FirmwareLimits:
        """The firmware's integer limits for this rig (its road radius) and thresholds."""
        speeds = self.thresholds.road_omegas_radps(load_plant(self.rig.params).params.road_radius_m)
        limits = FirmwareLimits.from_speeds(*speeds, self.rig.duty_clamp)
        limits.check()
        return limits


def load(path: str) -> EmulatorConfig:
    return load_with_sets(EmulatorConfig, path)

