"""The arm gate: the one check between a command's effective config and the bus.

A config drives a real rig when its bus can reach hardware (firmware_protocol.bus.
hardware_reach: anything but the host-local bus, python-can's `virtual`,
the SIL harness's in-process bus or a vcan device) or when it says so itself
(`safety.require_arm`). Such a config runs only with --arm, in realtime (a real rig's
firmware keeps its own 1 ms time; lockstep is the emulator's), and within the real rig's
limits (firmware_protocol.contract: the brake driver's clamp, the overspeed trip).

Every command that runs the loop resolves its config (the file, then every override),
passes it to `clear()` before it starts anything, and hands the `Clearance` it gets to
`hil.run`, which takes no bare config and checks the clearance again where it opens the
bus. So no command, present or future, can reach a bus around the gate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from abs_hil.config import HilConfig
from firmware_protocol.bus import hardware_reach
from firmware_protocol.contract import KMH, OVERSPEED_TRIP_RPM, RIG_DUTY_CLAMP, RPM


class ArmRefused(ValueError):
    """The gate refused a config: one line naming what is wrong and what is allowed
    (exit 2, nothing started, nothing sent)."""


_ISSUED = object()  # only clear() makes a Clearance


@dataclass(frozen=True)
class Clearance:
    """A config the gate let through; `armed`: it drives a real rig and --arm was given."""
    config: HilConfig
    armed: bool
    _issued_by: object = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self._issued_by is not _ISSUED:
            raise TypeError("a Clearance comes from abs_hil.safety.arming.clear(), the arm gate")

    def verify(self) -> HilConfig:
        """The gate's decision, checked again where the bus is opened: the config needs
        no arming, or it was armed. Returns the config."""
        reason = arming_reason(self.config)
        if reason is not None and not self.armed:
            raise ArmRefused(f"this config drives a real rig ({reason}) and was not armed; nothing was sent")
        return self.config


def arming_reason(cfg: HilConfig) -> str | None:
    """Why this config needs --arm, or None when it cannot reach a rig."""
    reach = hardware_reach(cfg.bus)
    if reach is not None:
        return reach
    if cfg.safety.require_arm:
        return "safety.require_arm is true"
    return None


def overspeed_trip_kmh(cfg: HilConfig) -> float:
    """The real rig's overspeed trip as a road speed, on this config's road wheel."""
    return OVERSPEED_TRIP_RPM * RPM * cfg.estimator.road_radius_m / KMH


def clear(cfg: HilConfig, arm: bool, source: str) -> Clearance:
    """The gate. `cfg`: the command's effective config (every override applied); `arm`:
    whether --arm was given; `source`: how to name the config in a refusal (its file).
    Raises ArmRefused."""
    reason = arming_reason(cfg)
    if reason is None:
        return Clearance(cfg, False, _ISSUED)
    if not arm:
        raise ArmRefused(f"{source} drives a real rig ({reason}); nothing was sent. "
                         "Check the rig, then run again with --arm")
    if cfg.emulator.clock == "lockstep":
        raise ArmRefused(f"{source} drives a real rig ({reason}): --clock lockstep is refused, allowed: realtime "
                         "(a real rig's firmware keeps its own 1 ms time; lockstep is for the emulator)")
    clamp = cfg.controller.brake.duty_clamp
    if clamp > RIG_DUTY_CLAMP:
        raise ArmRefused(f"{source} drives a real rig ({reason}): controller.brake.duty_clamp={clamp:g} is above "
                         f"the rig's brake driver limit, allowed: at most {RIG_DUTY_CLAMP:g}")
    trip_kmh = overspeed_trip_kmh(cfg)
    if cfg.experiment.overspeed_kmh >= trip_kmh:
        raise ArmRefused(f"{source} drives a real rig ({reason}): experiment.overspeed_kmh="
                         f"{cfg.experiment.overspeed_kmh:g} is at or above the rig's {OVERSPEED_TRIP_RPM:g} rpm "
                         f"overspeed trip ({trip_kmh:.1f} km/h), allowed: below it")
    return Clearance(cfg, True, _ISSUED)
