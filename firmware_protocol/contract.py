"""The timing and safety rules of the link (firmware_protocol/README.md explains them)."""

from __future__ import annotations

import math

from .codec import BRAKE_COMMAND, CODECS, RIG_STATUS, RIG_THRESHOLDS, RIG_TIMING, WHEEL_ENCODERS

PERIOD_S = 0.001                 # the controller sends BrakeCommand(k) at t0 + k * PERIOD_S
# The wraps of the counters on the wire, from their widths in the DBC.
CYCLE_COUNTER_MODULO = 1 << BRAKE_COMMAND.signal_bits["cycle_counter"]        # also CycleEcho
SAMPLE_TIME_MODULO_US = 1 << WHEEL_ENCODERS.signal_bits["sample_time_us"]     # WheelEncoders.SampleTime
FIRMWARE_TIME_MODULO_MS = 1 << RIG_STATUS.signal_bits["firmware_time_ms"]     # RigStatus.FirmwareTime
REPLIES_MODULO = 1 << RIG_TIMING.signal_bits["replies"]                       # RigTiming.Replies
REPLY_DELAY_MAX_US = (1 << RIG_TIMING.signal_bits["reply_delay_max_us"]) - 1  # RigTiming's delays saturate here
THRESHOLDS_SEQUENCE_MODULO = 1 << RIG_THRESHOLDS.signal_bits["sequence"]      # RigThresholds.Sequence
REPLY_DEADLINE_S = 0.0008        # WheelEncoders(k) must reach the controller by t_k + this
FIRMWARE_REPLY_BUDGET_US = 200  # the firmware queues the reply within this of receiving
# (RigTiming reports the worst delay of each window in whole us; the controller counts the
# windows over budget, it does not fault on them: the deadline above is what it enforces.)
# The two timeouts below leave room for the whole-machine stalls of 20-30 ms measured on
# the project's VMs (both processes held up at once); a dedicated rig PC could halve them.
WATCHDOG_TIMEOUT_S = 0.050       # no usable BrakeCommand for this long -> firmware SAFE
CONTROLLER_MAX_MISSED_REPLIES = 40   # consecutive cycles without a usable reply -> controller fault
# (40 rides out a 30 ms firmware or machine stall and still gives up before the watchdog)
STATUS_TIMEOUT_S = 0.100         # no usable RigStatus for this long -> controller link fault
KMH = 1 / 3.6                    # m/s per km/h
RPM = 2 * math.pi / 60           # rad/s per rpm
# The experiment's road-speed thresholds (the paper's §3.2): the firmware applies and
# reports them (RigThresholds), the controller checks that they are the ones it expects.
SPIN_UP_SPEED_KMH = 70.0         # drive off, braking starts
MIN_SPEED_KMH = 10.8             # 3 m/s: below it full brake, no ABS
OVERSPEED_TRIP_RPM = 2344.0      # the real rig's hardware trip (road wheel, 87 km/h)
RIG_DUTY_CLAMP = 0.7             # the real rig's brake driver: its power supply's current limit
STOPPED_SPEED_RADPS = 0.01 * RPM # road wheel below 0.01 rpm ...
STOPPED_HOLD_S = 0.5                             # ... for this long: STOPPED


def check_speed_thresholds(spin_up_speed_kmh: float, min_speed_kmh: float) -> None:
    """Both sides' rule for the thresholds: 0 < minimum < spin-up (ValueError naming them)."""
    if not min_speed_kmh > 0.0:
        raise ValueError(f"min_speed_kmh={min_speed_kmh:g} is out of range, allowed (0, spin_up_speed_kmh)")
    if min_speed_kmh >= spin_up_speed_kmh:
        raise ValueError(f"min_speed_kmh={min_speed_kmh:g} must be below spin_up_speed_kmh={spin_up_speed_kmh:g}")


# A controller sends one BrakeCommand a period, so within the watchdog's 50 ms its
# CycleCounter moves on by about 50 (a little more after a late send); after a longer
# silence the firmware is SAFE and its next command starts a new session anyway. Ahead by
# at most this much, then: a replay 1..3995 cycles old is stale (with 1..2047 ahead, one
# 2049 cycles old was taken as new).
COMMAND_MAX_STEP = 100


def cycle_is_newer(cycle: int, last_accepted: int) -> bool:
    """The firmware's stale-command rule: a BrakeCommand's CycleCounter must be ahead of
    the last accepted one by 1..COMMAND_MAX_STEP (README: stale frames)."""
    return 0 < (cycle - last_accepted) % CYCLE_COUNTER_MODULO <= COMMAND_MAX_STEP


def frame_bits_worst_case(data_bytes: int) -> int:
    """Bits on the wire of a classic CAN frame with an 11-bit ID, worst-case stuffing.

    47 bits of framing (SOF, ID, RTR, IDE, r0, DLC, CRC, delimiters, ACK, EOF and the
    3-bit interframe space) plus the data; of these, the 34 + 8n bits from SOF to the
    CRC are stuffed, at worst one stuff bit per 4 after the first (Davis et al., 2007).
    """
    return 47 + 8 * data_bytes + (34 + 8 * data_bytes - 1) // 4


def bus_load(bitrate_bps: int) -> float:
    """Worst-case fraction of the bus used by all cyclic frames of the contract."""
    bits_per_s = sum(frame_bits_worst_case(c.length) / c.cycle_time_s for c in CODECS.values())
    return float(bits_per_s / bitrate_bps)


class Standstill:
    """The STOPPED criterion, one home for the firmware and the SIL harness: the road wheel
    below STOPPED_SPEED_RADPS for STOPPED_HOLD_S without a break."""

    def __init__(self) -> None:
        self.since_s: float | None = None   # when the wheel came to rest; None while it turns

    def reset(self) -> None:
        self.since_s = None

    def update(self, t_s: float, road_omega_radps: float) -> bool:
        """True once the wheel has been at rest for the hold time, up to t_s."""
        if road_omega_radps < STOPPED_SPEED_RADPS:
            self.since_s = t_s if self.since_s is None else self.since_s
            return t_s - self.since_s >= STOPPED_HOLD_S
        self.since_s = None
        return False
