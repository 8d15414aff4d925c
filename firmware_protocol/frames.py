"""The contract's frames as typed values. Field names are the DBC's signal names in
snake_case with the signal's unit as suffix (us, ms, radps); a test keeps them in step."""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple


class Request(IntEnum):
    IDLE = 0
    SPIN_UP = 1
    BRAKE = 2
    FULL_BRAKE = 3
    RELEASE = 4
    RESET = 5


class FirmwareState(IntEnum):
    IDLE = 0
    SPIN_UP = 1
    BRAKING = 2
    FULL_BRAKE = 3
    STOPPED = 4
    SAFE = 5


class BrakeCommand(NamedTuple):
    """Controller -> rig, every 1 ms cycle."""
    request: Request
    cycle_counter: int          # k mod 4096
    brake_duty: float           # [0, 1]
    drive_duty: float           # [0, 1]
    counter: int = 0            # E2E, set by the sender
    crc: int = 0                # E2E, computed on encode


class WheelEncoders(NamedTuple):
    """Rig -> controller, the reply to BrakeCommand(k)."""
    cycle_echo: int             # the command's cycle_counter
    wheel_count: int            # low 14 bits of the upper wheel's counter
    road_count: int             # low 14 bits of the road wheel's counter
    sample_time_us: int         # firmware clock at sampling, mod 4096 us
    counter: int = 0
    crc: int = 0


class RigStatus(NamedTuple):
    """Rig -> controller, every 10 ms."""
    state: FirmwareState
    fault_watchdog: int
    fault_overspeed: int
    fault_bad_frames: int
    fault_supply: int
    bad_frames: int
    applied_brake_duty: float
    applied_drive_duty: float   # 8-bit on the wire
    firmware_time_ms: int       # mod 65536 ms: the frame's freshness
    counter: int = 0
    crc: int = 0


class RigTiming(NamedTuple):
    """Rig -> controller, every 10 ms: the firmware's own reply timing."""
    reply_delay_last_us: int    # both delays saturate at 4095 us
    reply_delay_max_us: int
    replies: int                # mod 4096
    firmware_time_ms: int       # as in RigStatus: the frame's freshness
    counter: int = 0
    crc: int = 0


class RigThresholds(NamedTuple):
    """Rig -> controller, every 100 ms: the firmware's configured limits."""
    sequence: int               # frames sent, mod 4096: the frame's freshness
    spin_up_speed_radps: float
    min_speed_radps: float
    overspeed_limit_radps: float
    brake_duty_clamp: float
    counter: int = 0
    crc: int = 0
