"""The run's supervisor: the same phases as the firmware, and every reason to stop.

It decides what the controller asks of the rig each cycle; the slip controller only
runs in the ABS phase. Any fault latches FAULT, whose command is the safe one.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum

from firmware_protocol.contract import STANDSTILL_MAX_COUNTS, STANDSTILL_TICKS
from firmware_protocol.encoder import count_delta
from firmware_protocol.frames import FirmwareState, Request


class Phase(IntEnum):
    RESTART = 0          # RESET until the rig is IDLE: at connection, and between repeated runs
    SPIN_UP = 1
    ABS = 2
    FULL_BRAKE = 3
    STOPPED = 4
    FAULT = 5
    COAST = 6            # an identification run's coast-down: brake released, until both wheels stand


class FaultKind(Enum):
    """Why a run ended in FAULT; summary.json says it as `fault.kind`."""
    REPLIES_LOST = "replies_lost"      # too many cycles in a row without a usable reply
    REPLY_SHARE = "reply_share"        # too few usable replies over the sliding window
    OVERRUN = "overrun"                # the loop overran too many cycles in a row
    STATUS_LOST = "status_lost"        # no RigStatus for too long
    NO_ANSWER = "no_answer"            # nobody answered the first commands
    FIRMWARE_SAFE = "firmware_safe"    # the rig went to SAFE (watchdog or overspeed trip)
    OVERSPEED = "overspeed"            # the controller's own overspeed limit
    THRESHOLDS = "thresholds"          # the firmware's thresholds are not the experiment's
    BAD_DUTY = "bad_duty"              # the controller computed a duty outside [0, clamp]
    WHEEL_LOCK = "wheel_lock"          # an identification program's wheel stayed locked
    TIMEOUT = "timeout"                # no STOPPED within the experiment's max duration
    INTERRUPTED = "interrupted"        # a signal (Ctrl-C, SIGTERM, SIGHUP)
    SECOND_CONTROLLER = "second_controller"  # a BrakeCommand on the bus that this run did not send
    INTERNAL = "internal"              # an error in the loop: the bus, the codec, the controller, telemetry


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    detail: str                        # for people: what happened, and what to check

    def __str__(self) -> str:
        return self.detail


@dataclass(frozen=True)
class Limits:
    min_speed_mps: float           # below it: full brake, no ABS
    overspeed_mps: float           # the controller's own trip, at or below the firmware's
    max_missed_replies: int
    max_overruns: int
    status_timeout_cycles: int
    min_replies_per_window: int = 0      # usable replies in the last REPLY_WINDOW_CYCLES, at least
    connect_timeout_cycles: int = 1000   # the rig must answer within this
    # The firmware's spin-up threshold: ABS starts when the road-speed estimate reaches it,
    # not up to a RigStatus period (10 ms, 0.2 m of road at 70 km/h) later (None: on RigStatus only)
    spin_up_mps: float | None = None
    # Identification programs: a wheel locked (slip above LOCKED_SLIP) for longer than this
    # while braking, although the program's guard released the brake, is a fault (0: off).
    max_lock_cycles: int = 0


REPLY_WINDOW_CYCLES = 500  # half a second: a VM stall or a burst of late replies is no steady loss
LOCKED_SLIP = 0.95
# A coast-down ends when neither counter has moved more than STANDSTILL_COUNTS from where it
# stood STANDSTILL_CYCLES ago: the firmware's own STOPPED rule (contract.Standstill), one
# cycle a tick. Judged on the counts, not on the speed estimates: a one-count dither (a real
# encoder at rest, or rig-sim's jitter fault) keeps an estimate above any small speed, but
# never moves a counter more than two counts from where it was.
STANDSTILL_COUNTS = STANDSTILL_MAX_COUNTS
STANDSTILL_CYCLES = STANDSTILL_TICKS


class Supervisor:
    def __init__(self, limits: Limits, repeat: bool = False, descents: int = 1):
        self.limits = limits
        self.repeat = repeat
        self.descents = descents  # spin-ups and descents before STOPPED (unless repeat: for ever)
        # Start by making sure the rig answers and is IDLE (a real rig may still be STOPPED).
        self.phase = Phase.RESTART
        self.connected = False
        self.last_reply_ok = False
        self.runs_completed = 0
        self.fault: Fault | None = None
        self.missed_streak = 0
        # A steady heavy loss never misses 40 in a row but leaves the controller blind:
        # usable replies are also counted over a sliding window.
        self._window = bytearray(REPLY_WINDOW_CYCLES)
        self._window_k = 0
        self._window_ok = 0
        self.overrun_streak = 0
        self.cycles_since_status = 0
        self.brake_start_cycle: int | None = None
        self.spin_up_start_cycle: int | None = None
        self.connected_cycle: int | None = None
        self.lock_streak = 0
        self.standstill_streak = 0
        self._hold_counts: tuple[int, int] | None = None  # where the counters stood when the hold began

    def fail(self, kind: FaultKind, detail: str) -> None:
        """Latch FAULT; the first fault is the one reported."""
        if self.fault is None:
            self.fault = Fault(kind, detail)
        self.phase = Phase.FAULT

    def note_reply(self, ok: bool) -> None:
        self.last_reply_ok = ok
        if not self.connected:
            return  # before the first answer, silence is start-up, not a fault
        if ok:
            self.missed_streak = 0
        else:
            self._note_missed(1)
        i = self._window_k % REPLY_WINDOW_CYCLES
        self._window_ok += ok - self._window[i]
        self._window[i] = ok
        self._window_k += 1
        if self._window_k >= REPLY_WINDOW_CYCLES and self._window_ok < self.limits.min_replies_per_window:
            self.fail(FaultKind.REPLY_SHARE,
                      f"only {self._window_ok} of the last {REPLY_WINDOW_CYCLES} cycles had a usable WheelEncoders "
                      f"reply (minimum {self.limits.min_replies_per_window}): the link loses most frames")

    def _note_missed(self, periods: int) -> None:
        self.missed_streak += periods
        if self.missed_streak > self.limits.max_missed_replies:
            self.fail(FaultKind.REPLIES_LOST, f"no usable WheelEncoders reply for {self.missed_streak} cycles in a row "
                      f"(the rig or emulator stopped answering)")

    def note_skipped(self, periods: int) -> None:
        """The deadlines the loop skipped before this cycle began (0: it is on time).

        After a cycle with a usable reply that is the loop's own slowness: an overrun. After
        one without, the loop waited out the reply deadline, and the periods it skipped had
        no reply either: they are missed replies and leave the overrun count as it was. A
        rig that stops answering is so named (REPLIES_LOST) after max_missed_replies periods
        without a reply, not as the loop's overrun after max_overruns slow silent cycles.
        """
        if periods and not self.last_reply_ok:
            if self.connected:
                self._note_missed(periods)
            return
        self.overrun_streak = self.overrun_streak + 1 if periods else 0
        if self.overrun_streak > self.limits.max_overruns:
            self.fail(FaultKind.OVERRUN, f"the 1 ms loop overran {self.overrun_streak} cycles in a row")

    def note_slip(self, slip: float) -> None:
        """An identification program's slip estimate while braking (max_lock_cycles)."""
        self.lock_streak = self.lock_streak + 1 if self.phase is Phase.ABS and slip > LOCKED_SLIP else 0
        if self.limits.max_lock_cycles and self.lock_streak > self.limits.max_lock_cycles:
            self.fail(FaultKind.WHEEL_LOCK, f"the wheel stayed locked (slip above {LOCKED_SLIP:g}) for "
                      f"{self.lock_streak} ms with the brake released: check the brake and its driver")

    def coast(self) -> None:
        """Braking ends in a coast-down with the brake released (an identification program)."""
        if self.phase is Phase.ABS:
            self.phase = Phase.COAST
            self.standstill_streak = 0
            self._hold_counts = None

    def note_counts(self, wheel_count: int, road_count: int, bits: int) -> None:
        """A reply's counters (`bits` wide, wrapping) during a coast-down: a move beyond the
        dither starts the hold again."""
        if self.phase is not Phase.COAST:
            return
        hold = self._hold_counts
        if hold is None or max(abs(count_delta(wheel_count, hold[0], bits)),
                               abs(count_delta(road_count, hold[1], bits))) > STANDSTILL_COUNTS:
            self._hold_counts = (wheel_count, road_count)
            self.standstill_streak = 0

    def step(self, k: int, road_speed_mps: float, fw_state: FirmwareState | None, status_fresh: bool,
             limits_checked: bool) -> Request:
        """Advance the phase for cycle k; return the request to send. `limits_checked`: the
        rig has reported its thresholds and limits and they were found safe (a rig that
        reports unsafe ones is failed by the caller); until then no run starts."""
        lim = self.limits
        self.cycles_since_status = 0 if status_fresh else self.cycles_since_status + 1
        if not self.connected:
            if fw_state is not None and self.last_reply_ok:
                self.connected = True
                self.connected_cycle = k
            elif k > lim.connect_timeout_cycles:
                self.fail(FaultKind.NO_ANSWER,
                          f"nobody answered within {lim.connect_timeout_cycles} ms of the first command: check "
                          "that the rig is powered and on this bus, or that rig-sim runs with the same channel "
                          "and port")
        if self.phase is not Phase.FAULT and self.connected:
            if self.cycles_since_status > lim.status_timeout_cycles:
                self.fail(FaultKind.STATUS_LOST, f"no RigStatus for {self.cycles_since_status} ms")
            elif fw_state is FirmwareState.SAFE:
                self.fail(FaultKind.FIRMWARE_SAFE, "the rig firmware went to SAFE (watchdog or overspeed trip)")
            elif road_speed_mps > lim.overspeed_mps:
                self.fail(FaultKind.OVERSPEED,
                          f"road speed {road_speed_mps:.1f} m/s above the overspeed limit {lim.overspeed_mps:.1f} m/s")
        phase = self.phase
        # The firmware decides when the threshold is reached (it switches the drive off and
        # applies the brake command then in force); the controller's own estimate reaching
        # it starts the brake commands at once, while the drive stays on until the firmware
        # has switched (ControlCycle.compute).
        if phase is Phase.SPIN_UP and (fw_state is FirmwareState.BRAKING or (
                fw_state is FirmwareState.SPIN_UP and lim.spin_up_mps is not None
                and road_speed_mps >= lim.spin_up_mps)):
            self.phase = phase = Phase.ABS
            self.brake_start_cycle = k
        if phase is Phase.ABS and (road_speed_mps < lim.min_speed_mps or fw_state is FirmwareState.FULL_BRAKE):
            self.phase = phase = Phase.FULL_BRAKE
        if phase is Phase.COAST and self._hold_counts is not None:
            self.standstill_streak += 1
        if (phase is Phase.FULL_BRAKE and fw_state is FirmwareState.STOPPED) or (
                phase is Phase.COAST and self.standstill_streak >= STANDSTILL_CYCLES):
            self.runs_completed += 1
            again = self.repeat or self.runs_completed < self.descents
            self.phase = phase = Phase.RESTART if again else Phase.STOPPED
        if phase is Phase.RESTART and self.connected and fw_state is FirmwareState.IDLE:
            if limits_checked:
                self.phase = phase = Phase.SPIN_UP
                self.brake_start_cycle = None
                self.spin_up_start_cycle = k
            elif k - self.connected_cycle > lim.connect_timeout_cycles:  # type: ignore[operator]  # set: connected
                self.fail(FaultKind.THRESHOLDS, f"the rig answers but did not report its limits (RigThresholds) "
                          f"within {lim.connect_timeout_cycles} ms: nothing is driven before they are checked")
                phase = self.phase
        return _REQUEST[phase]

    def seconds_braking(self, k: int, period_s: float) -> float:
        return 0.0 if self.brake_start_cycle is None else (k - self.brake_start_cycle) * period_s

    def seconds_spinning_up(self, k: int, period_s: float) -> float:
        return 0.0 if self.spin_up_start_cycle is None else (k - self.spin_up_start_cycle) * period_s


_REQUEST = {Phase.RESTART: Request.RESET, Phase.SPIN_UP: Request.SPIN_UP, Phase.ABS: Request.BRAKE,
            Phase.FULL_BRAKE: Request.FULL_BRAKE, Phase.STOPPED: Request.RELEASE, Phase.FAULT: Request.RELEASE,
            Phase.COAST: Request.RELEASE}
