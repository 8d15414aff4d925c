"""The rig firmware's core, in Python: exactly what firmware/abs_rig_fw.c does, call for call.

What a real firmware sees is all it is given: a frame's bytes, its 1 ms tick, its clock in
integer microseconds (32 bits, wrapping) and its two 32-bit encoder counters. It answers
with the frames to send and the two PWM outputs in PWM counts. Everything else (the
physics, the brake's lag and dead time, the road change, faults on the wire) is the
emulator's, around it (rig_sim/emulator.py). A differential test keeps the two cores equal
byte for byte (tests/test_firmware_core_diff.py); docs/firmware.md says which rule is where.
"""

from __future__ import annotations

from typing import NamedTuple

from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS, RIG_THRESHOLDS, RIG_TIMING, WHEEL_ENCODERS, FrameCodec
from firmware_protocol.contract import (
    FIRMWARE_TIME_MODULO_MS,
    PERIOD_S,
    REPLIES_MODULO,
    REPLY_DELAY_MAX_US,
    SAMPLE_TIME_MODULO_US,
    SPEED_WINDOW_TICKS,
    THRESHOLDS_SEQUENCE_MODULO,
    WATCHDOG_TIMEOUT_S,
    FirmwareLimits,
    Standstill,
    cycle_is_newer,
)
from firmware_protocol.e2e import COUNTER_MODULO, E2EChecker, E2EStatus
from firmware_protocol.frames import FirmwareState, Request
from firmware_protocol.pwm import PWM_LEVELS

U32 = 0xFFFFFFFF
WATCHDOG_US = round(WATCHDOG_TIMEOUT_S * 1e6)
SESSION_GAP_US = WATCHDOG_US  # a silence longer than the watchdog: the next good command starts a new session
STATUS_EVERY_TICKS = round(RIG_STATUS.cycle_time_s / PERIOD_S)
THRESHOLDS_EVERY_TICKS = round(RIG_THRESHOLDS.cycle_time_s / PERIOD_S)
BAD_FRAMES_MAX = (1 << RIG_STATUS.signal_bits["bad_frames"]) - 1
DRIVE_REPORT_LEVELS = (1 << RIG_STATUS.signal_bits["applied_drive_duty"]) - 1
REQUESTS = len(Request)
_ACTIVE = (FirmwareState.SPIN_UP, FirmwareState.BRAKING, FirmwareState.FULL_BRAKE)
_COUNT_MASK = (1 << WHEEL_ENCODERS.signal_bits["wheel_count"]) - 1


class Output(NamedTuple):
    """What one call hands the hardware layer: frames to send, in order, and the outputs."""
    frames: tuple[tuple[int, bytes], ...]
    brake_pwm: int   # 0..PWM_LEVELS, in force from this call on
    drive_pwm: int
    state: FirmwareState  # after the call


# The state a differential test compares after every call, in this order (abs_rig_fw_snapshot).
STATE_FIELDS = ("state", "fault_watchdog", "fault_overspeed", "bad_frames", "bad_since_status", "brake_pwm",
                "drive_pwm", "cmd_brake_raw", "cmd_drive_raw", "ticks", "road_speed_counts", "standstill_held",
                "has_last_cycle", "last_cycle", "new_session", "last_accept_us", "last_command_us", "replies",
                "reply_delay_last_us", "reply_delay_max_us", "other_frames", "rx_ok", "rx_ok_some_lost",
                "rx_repeated", "rx_wrong_sequence", "rx_wrong_crc", "rx_wrong_length", "rx_undefined_value",
                "rx_stale")


def _signed32(v: int) -> int:
    v &= U32
    return v - (1 << 32) if v & 0x80000000 else v


class FirmwareCore:
    def __init__(self, limits: FirmwareLimits):
        limits.check()
        self.limits = limits
        self.state = FirmwareState.IDLE
        self.fault_watchdog = False
        self.fault_overspeed = False
        self.bad_frames = 0
        self.bad_since_status = False
        self.brake_pwm = self.drive_pwm = 0
        self.cmd_brake_raw = self.cmd_drive_raw = 0
        self.ticks = 0
        self._road_window = [0] * SPEED_WINDOW_TICKS  # the road counter at each of the last ticks
        self._window_filled = False
        self.road_speed_counts = 0                     # road counts over the last SPEED_WINDOW_TICKS
        self._standstill = Standstill()
        self.has_last_cycle = False
        self.last_cycle = 0
        self.new_session = True
        self.last_accept_us = 0
        self.has_command = False
        self.last_command_us = 0
        self.replies = 0
        self.reply_delay_last_us = 0
        self.reply_delay_max_us = 0
        self.other_frames = 0
        self.e2e = E2EChecker(BRAKE_COMMAND.max_delta_counter)
        self.rx_wrong_length = self.rx_undefined_value = self.rx_stale = 0
        self._tx_counters = {WHEEL_ENCODERS.frame_id: 0, RIG_STATUS.frame_id: 0, RIG_TIMING.frame_id: 0,
                             RIG_THRESHOLDS.frame_id: 0}

    # -- the two entry points ---------------------------------------------------------
    def on_frame(self, frame_id: int, data: bytes | None, t_us: int, wheel_count: int, road_count: int) -> Output:
        """A frame received at t_us; the counters as sampled then (they go into the reply)."""
        frames: list[tuple[int, bytes]] = []
        if frame_id != BRAKE_COMMAND.frame_id:
            self.other_frames = (self.other_frames + 1) & U32
            return self._output(frames)
        if not self.new_session and (t_us - self.last_accept_us) & U32 > SESSION_GAP_US:
            self.new_session = True
            self.e2e.reset()
        if data is None or len(data) != BRAKE_COMMAND.length:
            self.rx_wrong_length += 1
            self._bad_frame()
            return self._output(frames)
        crc_ok = BRAKE_COMMAND.crc_ok(data)
        raw = BRAKE_COMMAND.unpack_raw(data)
        request, cycle, brake_raw, drive_raw, counter = raw[0], raw[1], raw[2], raw[3], raw[4]
        if crc_ok:
            if request >= REQUESTS:
                self.rx_undefined_value += 1
                self._bad_frame()
                return self._output(frames)
            if not (self.new_session or not self.has_last_cycle or cycle_is_newer(cycle, self.last_cycle)):
                self.rx_stale += 1
                return self._output(frames)
        status = self.e2e.check(counter, crc_ok, fresh=crc_ok)
        if status is E2EStatus.WRONG_CRC:
            self._bad_frame()
        if not status.usable:
            return self._output(frames)
        self.new_session = False
        self.last_accept_us = t_us & U32
        frames.append(self._frame(WHEEL_ENCODERS.frame_id, WHEEL_ENCODERS, (
            cycle, wheel_count & _COUNT_MASK, road_count & _COUNT_MASK, t_us % SAMPLE_TIME_MODULO_US)))
        self.replies = (self.replies + 1) & U32
        self._command(Request(request), brake_raw, drive_raw, t_us)
        self.has_last_cycle, self.last_cycle = True, cycle
        return self._output(frames)

    def tick(self, t_us: int, wheel_count: int, road_count: int) -> Output:
        """The 1 ms timer: speeds, limits, the watchdog, and the periodic frames."""
        del wheel_count  # the firmware decides on the road wheel alone; the upper one it only reports
        self.ticks = ticks = (self.ticks + 1) & U32
        window = self._road_window
        if not self._window_filled:
            window[:] = [road_count] * SPEED_WINDOW_TICKS
            self._window_filled = True
        i = ticks % SPEED_WINDOW_TICKS
        self.road_speed_counts = speed = _signed32(road_count - window[i])
        window[i] = road_count
        standing = self._standstill.update(road_count)
        lim = self.limits
        if speed > lim.overspeed_counts and not self.fault_overspeed:
            self.fault_overspeed = True
            self._enter_safe()
        elif self.fault_overspeed and standing:
            self.fault_overspeed = False  # latched until the road wheel stops
        if (self.state in _ACTIVE and self.has_command
                and (t_us - self.last_command_us) & U32 > WATCHDOG_US):
            self.fault_watchdog = True
            self._enter_safe()
        if self.state is FirmwareState.SPIN_UP and speed >= lim.spin_up_counts:
            self.state = FirmwareState.BRAKING
            self._apply_outputs()
        if self.state is FirmwareState.BRAKING and speed < lim.min_speed_counts:
            self._enter_full_brake()
        elif self.state is FirmwareState.FULL_BRAKE and standing:
            self.state = FirmwareState.STOPPED
            self._apply_outputs()
        frames: list[tuple[int, bytes]] = []
        if ticks % STATUS_EVERY_TICKS == 0:
            frames.append(self._status())
            frames.append(self._frame(RIG_TIMING.frame_id, RIG_TIMING, (
                min(self.reply_delay_last_us, REPLY_DELAY_MAX_US), min(self.reply_delay_max_us, REPLY_DELAY_MAX_US),
                self.replies % REPLIES_MODULO, ticks % FIRMWARE_TIME_MODULO_MS)))
            self.reply_delay_max_us = 0
        if ticks % THRESHOLDS_EVERY_TICKS == 0:
            frames.append(self._frame(RIG_THRESHOLDS.frame_id, RIG_THRESHOLDS, (
                (ticks // THRESHOLDS_EVERY_TICKS - 1) % THRESHOLDS_SEQUENCE_MODULO, lim.spin_up_raw,
                lim.min_speed_raw, lim.overspeed_raw, lim.brake_clamp_raw)))
        return self._output(frames)

    def note_reply_delay(self, delay_us: int) -> None:
        """The hardware layer's measure of the last reply: received to queued, in us."""
        self.reply_delay_last_us = delay_us & U32
        self.reply_delay_max_us = max(self.reply_delay_max_us, delay_us & U32)

    # -- the state machine ------------------------------------------------------------
    def _command(self, request: Request, brake_raw: int, drive_raw: int, t_us: int) -> None:
        self.has_command, self.last_command_us = True, t_us & U32
        state = self.state
        if request is Request.RESET:
            # Not until the road wheel has stopped after a trip; in IDLE there is nothing to reset.
            if state is not FirmwareState.IDLE and not (state is FirmwareState.SAFE and self.fault_overspeed):
                self.state = FirmwareState.IDLE
                self.fault_watchdog = False
                self.bad_frames = 0
        elif request is Request.RELEASE:
            if state in _ACTIVE:
                self.state = FirmwareState.IDLE
        elif request is Request.SPIN_UP and state is FirmwareState.IDLE:
            self.state = FirmwareState.SPIN_UP
        elif request is Request.FULL_BRAKE and state is FirmwareState.BRAKING:
            self._enter_full_brake()
        self.cmd_brake_raw, self.cmd_drive_raw = brake_raw, drive_raw
        self._apply_outputs()

    def _apply_outputs(self) -> None:
        state = self.state
        if state is FirmwareState.SPIN_UP:
            self.brake_pwm, self.drive_pwm = 0, self.cmd_drive_raw  # 12 bits: never above PWM_LEVELS
        elif state is FirmwareState.BRAKING:
            self.brake_pwm, self.drive_pwm = min(self.cmd_brake_raw, self.limits.brake_clamp_pwm), 0
        elif state is FirmwareState.FULL_BRAKE:
            self.brake_pwm, self.drive_pwm = self.limits.brake_clamp_pwm, 0
        else:
            self.brake_pwm = self.drive_pwm = 0

    def _enter_full_brake(self) -> None:
        self.state = FirmwareState.FULL_BRAKE
        self._standstill.reset()
        self._apply_outputs()

    def _enter_safe(self) -> None:
        self.state = FirmwareState.SAFE
        self._standstill.reset()
        self._apply_outputs()

    def _bad_frame(self) -> None:
        self.bad_frames = min(self.bad_frames + 1, BAD_FRAMES_MAX)
        self.bad_since_status = True

    # -- frames -----------------------------------------------------------------------
    def _frame(self, frame_id: int, codec: FrameCodec, fields: tuple[int, ...]) -> tuple[int, bytes]:
        counter = self._tx_counters[frame_id]
        self._tx_counters[frame_id] = (counter + 1) % COUNTER_MODULO
        return frame_id, codec.pack_raw((*fields, counter, 0))

    def _status(self) -> tuple[int, bytes]:
        bad, self.bad_since_status = self.bad_since_status, False
        drive_raw = (self.drive_pwm * DRIVE_REPORT_LEVELS + PWM_LEVELS // 2) // PWM_LEVELS
        return self._frame(RIG_STATUS.frame_id, RIG_STATUS, (
            int(self.state), int(self.fault_watchdog), int(self.fault_overspeed), int(bad), 0, self.bad_frames,
            self.brake_pwm, drive_raw, self.ticks % FIRMWARE_TIME_MODULO_MS))

    def _output(self, frames: list[tuple[int, bytes]]) -> Output:
        return Output(tuple(frames), self.brake_pwm, self.drive_pwm, self.state)

    # -- what the emulator and the tests read -----------------------------------------
    @property
    def active(self) -> bool:
        """Spinning up or braking: the watchdog is armed."""
        return self.state in _ACTIVE

    @property
    def standstill_held(self) -> int:
        return self._standstill.held_ticks

    def rx_summary(self) -> dict[str, int]:
        """As StreamReceiver.summary(): every BrakeCommand's classification, counted."""
        return {**self.e2e.summary(), "WRONG_LENGTH": self.rx_wrong_length,
                "UNDEFINED_VALUE": self.rx_undefined_value, "STALE": self.rx_stale}

    def snapshot(self) -> tuple[int, ...]:
        c = self.e2e.counts
        values = {**{f: getattr(self, f) for f in STATE_FIELDS if not f.startswith("rx_")},
                  "rx_ok": c[E2EStatus.OK], "rx_ok_some_lost": c[E2EStatus.OK_SOME_LOST],
                  "rx_repeated": c[E2EStatus.REPEATED], "rx_wrong_sequence": c[E2EStatus.WRONG_SEQUENCE],
                  "rx_wrong_crc": c[E2EStatus.WRONG_CRC], "rx_wrong_length": self.rx_wrong_length,
                  "rx_undefined_value": self.rx_undefined_value, "rx_stale": self.rx_stale}
        return tuple(int(values[f]) & U32 for f in STATE_FIELDS)

