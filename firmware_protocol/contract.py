"""The timing and safety rules of the link (firmware_protocol/README.md explains them)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

from .codec import BRAKE_COMMAND, CODECS, RIG_STATUS, RIG_THRESHOLDS, RIG_TIMING, WHEEL_ENCODERS
from .encoder import RAD_PER_COUNT, count_delta
from .pwm import PWM_LEVELS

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
# What a firmware sees of the wheels is its two 32-bit encoder counters and its 1 ms tick;
# every speed it decides on is counts over a window of ticks (README: the firmware's rules).
SPEED_WINDOW_TICKS = 10          # thresholds and trip: road counts over the last 10 ticks
STANDSTILL_MAX_COUNTS = 2        # standing: the road counter within 2 counts of where it stood ...
STANDSTILL_TICKS = 500           # ... for 500 ticks (0.5 s): STOPPED, and the trip's latch released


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
    """The STOPPED criterion on a counter, one home for the firmware, the controller's
    coast-down end and the SIL harness: updated once a tick, True once the counter has stayed
    within STANDSTILL_MAX_COUNTS of where it stood for STANDSTILL_TICKS. A one-count dither (a
    real encoder at rest) never moves it further; 0.5 s cannot resolve a speed below a few
    counts per second (one count is 1.53 mrad), so no speed rule could do better."""

    def __init__(self) -> None:
        self.anchor: int | None = None  # where the counter stood when the hold began
        self.held_ticks = 0

    def reset(self) -> None:
        self.anchor = None
        self.held_ticks = 0

    def update(self, count: int) -> bool:
        """This tick's counter (any width that wraps at 32 bits or wider)."""
        if self.anchor is None or abs(count_delta(count, self.anchor)) > STANDSTILL_MAX_COUNTS:
            self.anchor, self.held_ticks = count, 0
            return False
        self.held_ticks = min(self.held_ticks + 1, STANDSTILL_TICKS)  # saturates: a firmware's counter is finite
        return self.held_ticks >= STANDSTILL_TICKS


SPEED_WINDOW_S = SPEED_WINDOW_TICKS * PERIOD_S
# The fastest a wheel can turn steadily and still be standing by that rule (6.1 mrad/s): a
# model that has speeds, not counts (rig_sim/ideal.py), takes this as stopped.
STANDSTILL_SPEED_RADPS = STANDSTILL_MAX_COUNTS * RAD_PER_COUNT / (STANDSTILL_TICKS * PERIOD_S)
# A threshold's speed as the firmware applies it is a whole number of counts per window;
# so the speed it reports (0.4 rad/s steps) is within half a step and one count per window
# of the speed asked for. The controller's check of RigThresholds allows exactly that.
THRESHOLD_TOLERANCE_RADPS = RIG_THRESHOLDS.resolution["spin_up_speed_radps"] / 2 + RAD_PER_COUNT / SPEED_WINDOW_S


def counts_per_window(omega_radps: float) -> float:
    """A road-wheel speed as counts over SPEED_WINDOW_TICKS."""
    return omega_radps * SPEED_WINDOW_S / RAD_PER_COUNT


def window_speed_radps(counts: int) -> float:
    return counts * RAD_PER_COUNT / SPEED_WINDOW_S


@dataclass(frozen=True)
class FirmwareLimits:
    """The firmware's thresholds, trip and clamp as the integers it compares with, converted
    once from speeds and a duty (Python, for the emulator's core and the generated header).

    Rounding, stated: "at or above" and "below" a speed compare a whole count with the
    speed's counts rounded up, "above" with them rounded down, so each integer rule holds
    exactly where the rule on the real-valued counts would; the clamp rounds down
    (0.7 x 4095 = 2866.5 -> 2866: never above the duty asked for). The reported (raw DBC)
    values are the speeds the integers stand for, rounded to the signal's step."""
    spin_up_counts: int     # SPIN_UP ends when the window's road counts reach this
    min_speed_counts: int   # BRAKING below this: full brake
    overspeed_counts: int   # above this: the trip
    brake_clamp_pwm: int    # the largest brake PWM it applies, of PWM_LEVELS
    spin_up_raw: int        # RigThresholds' raw values
    min_speed_raw: int
    overspeed_raw: int
    brake_clamp_raw: int

    @classmethod
    def from_speeds(cls, spin_up_radps: float, min_speed_radps: float, overspeed_radps: float,
                    duty_clamp: float) -> FirmwareLimits:
        spin_up = math.ceil(counts_per_window(spin_up_radps))
        minimum = math.ceil(counts_per_window(min_speed_radps))
        over = math.floor(counts_per_window(overspeed_radps))
        clamp = math.floor(Fraction(duty_clamp) * PWM_LEVELS)
        res = RIG_THRESHOLDS.resolution

        def raw(counts: int) -> int:
            return min(round(window_speed_radps(counts) / res["spin_up_speed_radps"]),
                       (1 << RIG_THRESHOLDS.signal_bits["spin_up_speed_radps"]) - 1)
        clamp_levels = (1 << RIG_THRESHOLDS.signal_bits["brake_duty_clamp"]) - 1
        return cls(spin_up, minimum, over, clamp, raw(spin_up), raw(minimum), raw(over),
                   round(Fraction(clamp * clamp_levels, PWM_LEVELS)))

    def check(self) -> None:
        if not 0 < self.min_speed_counts < self.spin_up_counts <= self.overspeed_counts:
            raise ValueError(f"firmware limits out of order: 0 < min {self.min_speed_counts} < spin-up "
                             f"{self.spin_up_counts} <= overspeed {self.overspeed_counts} counts per window")
