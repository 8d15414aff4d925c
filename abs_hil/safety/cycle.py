"""What the loop computes each cycle, from the frames it read to the next command, and
every decision of the run: the supervisor's, and those on the loop's own inputs (a stop
signal, the deadlines an overrun skipped, the time limit) and the safe-command countdown.

Deterministic and free of I/O and wall-clock time: the HIL loop drives it over the bus,
`abs-hil replay` drives it from a recorded can.log (and the stop signals that trace.csv
records) and must get the same commands, whatever ended the run.

One cycle k: `begin(k, stop_signal)` returns the command to send (the safe one from the
cycle that decides a fault on), `on_frame` takes each frame read, `compute()` the next
command; the run is over once `finished`.
"""

from __future__ import annotations

import signal

from abs_hil.config import HilConfig
from abs_hil.control.controller import SlipController
from abs_hil.control.estimator import SlipEstimator
from abs_hil.safety.programs import COAST, PROGRAMS, Program
from abs_hil.safety.supervisor import REPLY_WINDOW_CYCLES, FaultKind, Limits, Phase, Supervisor
from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS, RIG_THRESHOLDS, RIG_TIMING, WHEEL_ENCODERS
from firmware_protocol.contract import (
    CYCLE_COUNTER_MODULO,
    FIRMWARE_REPLY_BUDGET_US,
    KMH,
    SAMPLE_TIME_MODULO_US,
    THRESHOLD_TOLERANCE_RADPS,
)
from firmware_protocol.frames import BrakeCommand, FirmwareState, Request, RigThresholds, WheelEncoders
from firmware_protocol.receiver import StreamReceiver

# Drive off, brake released. Sent in every cycle after a fault or STOPPED, then the run ends.
SAFE_COMMAND = BrakeCommand(Request.RELEASE, 0, 0.0, 0.0)
SAFE_COMMAND_CYCLES = 5    # the safe command is repeated so that a lost frame cannot hide it
_ENDED = (Phase.STOPPED, Phase.FAULT)
# An identification program's wheel locked this long with the brake released is a fault:
# a released brake lets it spin up again within a few tens of ms (its 48 ms lag).
PROGRAM_MAX_LOCK_CYCLES = 300


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


class ControlCycle:
    def __init__(self, config: HilConfig):
        self.config = config
        period = config.period_s
        ex = config.experiment
        self.period_s = period
        self.estimator = SlipEstimator(config.estimator, period, WHEEL_ENCODERS.signal_bits["wheel_count"])
        self.controller = SlipController(config.controller, period)
        # An identification experiment's program drives and brakes in place of the controller.
        self.program = Program(PROGRAMS[ex.program]) if ex.program != "abs" else None
        self.supervisor = Supervisor(Limits(
            min_speed_mps=ex.min_speed_kmh * KMH, spin_up_mps=ex.spin_up_speed_kmh * KMH,
            overspeed_mps=ex.overspeed_kmh * KMH, max_missed_replies=config.safety.max_missed_replies,
            max_overruns=config.safety.max_overruns,
            status_timeout_cycles=round(config.safety.status_timeout_s / period),
            min_replies_per_window=round(config.safety.min_reply_share * REPLY_WINDOW_CYCLES),
            max_lock_cycles=PROGRAM_MAX_LOCK_CYCLES if self.program else 0), repeat=ex.repeat, descents=ex.descents)
        self.replies = StreamReceiver(WHEEL_ENCODERS, is_current=self._answers_this_cycle)
        # The slower frames are fresh by their own time or sequence, judged on the cycle clock.
        self.statuses = StreamReceiver(RIG_STATUS, clock=self._time_s)
        self.thresholds = StreamReceiver(RIG_THRESHOLDS, clock=self._time_s)
        self.timing = StreamReceiver(RIG_TIMING, clock=self._time_s)
        self.firmware_reply_delay_max_us = 0
        self.firmware_windows_over_reply_budget = 0  # RigTiming windows with a reply later than its budget
        self.brake_clamp = config.controller.brake.duty_clamp
        self.fw_state: FirmwareState | None = None
        self.fw_watchdog = False
        self.late_frames = 0
        self.foreign_frames = 0
        self.foreign_commands = 0  # BrakeCommands that another controller sent
        self.k = 0
        self.max_cycles = round(ex.max_duration_s / period)  # cycle k >= this: TIMEOUT
        self.stop_signal = 0      # the first stop signal the loop passed in (0: none)
        self.fault_cycle: int | None = None  # the cycle in which the run's fault was decided
        self.safe_commands_sent = 0
        self.reply = None
        self._status_fresh = False
        self._k_sample: int | None = None
        self._k_begun = -1      # the cycle last begun: a step of more than one is an overrun
        self._k_computed = -1   # the cycle of the last compute: a late loop skips some
        self._sample_time_us = 0
        self._threshold_mismatch: str | None = None
        self._thresholds_checked = False  # the rig's limits, reported in RigThresholds, judged
        # Outputs of the last compute, for the trace.
        self.slip_ref = 0.0
        self.slip = 0.0
        self.command = BrakeCommand(Request.RESET, 0, 0.0, 0.0)  # the supervisor starts in RESTART

    def begin(self, k: int, stop_signal: int = 0) -> BrakeCommand:
        """Open cycle k and return the command to send in it (its cycle counter is the
        sender's to set).

        The loop's own inputs are judged here, before anything goes out: `stop_signal`
        (a signal's number, 0 for none), the deadlines skipped since the cycle last begun
        (k's step, an overrun) and the time limit. A fault decided here, as any fault,
        replaces the command by the safe one in this same cycle.
        """
        sup = self.supervisor
        sup.note_skipped(max(k - self._k_begun - 1, 0))
        if stop_signal and not self.stop_signal:
            self.stop_signal = stop_signal
            if sup.phase not in _ENDED:  # a run already ending safely ends as it was
                sup.fail(FaultKind.INTERRUPTED, f"interrupted by {signal_name(stop_signal)}")
        if k >= self.max_cycles and sup.phase not in _ENDED:
            sup.fail(FaultKind.TIMEOUT,
                     f"the run did not reach STOPPED within {self.config.experiment.max_duration_s:g} s")
        if sup.phase is Phase.FAULT:
            self.command = SAFE_COMMAND
            if self.fault_cycle is None:
                self.fault_cycle = k
        if sup.phase in _ENDED:
            self.safe_commands_sent += 1
        self.k = self._k_begun = k
        self.reply = None
        self._status_fresh = False
        return self.command

    @property
    def finished(self) -> bool:
        """True once STOPPED or a fault has sent the safe command SAFE_COMMAND_CYCLES times."""
        return self.safe_commands_sent >= SAFE_COMMAND_CYCLES

    def fail_internal(self, detail: str) -> None:
        """An error outside the cycle's decisions (the bus, the codec, the controller,
        telemetry) ends the run: FAULT, and the safe command from now on."""
        self.force_safe(FaultKind.INTERNAL, detail)

    def on_frame(self, frame_id: int, data: bytes) -> bool:
        """Take one frame read from the bus; True when it is this cycle's reply."""
        if frame_id == WHEEL_ENCODERS.frame_id:
            reply = self.replies.accept(data)  # an answer to an earlier cycle is STALE
            if reply is None:
                return False
            self.reply = reply
            return True
        if frame_id == RIG_STATUS.frame_id:
            status = self.statuses.accept(data)
            if status is not None:
                self.fw_state = status.state
                self.fw_watchdog = status.fault_watchdog == 1  # why a SAFE firmware is SAFE (else the trip)
                self._status_fresh = True
        elif frame_id == RIG_THRESHOLDS.frame_id:
            reported = self.thresholds.accept(data)
            if reported is not None and self._threshold_mismatch is None:
                self._threshold_mismatch = self._check_thresholds(reported)
                self._thresholds_checked = True
        elif frame_id == RIG_TIMING.frame_id:
            timing = self.timing.accept(data)
            if timing is not None:
                self.firmware_reply_delay_max_us = max(self.firmware_reply_delay_max_us, timing.reply_delay_max_us)
                self.firmware_windows_over_reply_budget += timing.reply_delay_max_us > FIRMWARE_REPLY_BUDGET_US
        elif frame_id == BRAKE_COMMAND.frame_id:
            # The loop passes on none of its own (their echoes on the host-local bus). One that
            # is well formed another node sent: a second controller, or a log played onto the
            # bus, which the rig would obey as it does ours. A malformed one is the rig's to reject.
            if len(data) == BRAKE_COMMAND.length and BRAKE_COMMAND.crc_ok(data):
                self.foreign_commands += 1
                self.supervisor.fail(FaultKind.SECOND_CONTROLLER,
                                     "a BrakeCommand that this run did not send: another controller is on the "
                                     "bus (a second run on the same channel and port?); one controller per rig")
        else:
            self.foreign_frames += 1
        return False

    def on_late_frame(self) -> None:
        """A reply read after the cycle's deadline: counted, never used (its sample time
        would be outside the window the estimator's interval reconstruction assumes)."""
        self.late_frames += 1

    def _time_s(self) -> float:
        return self.k * self.period_s

    def _answers_this_cycle(self, reply: WheelEncoders) -> bool:
        return reply.cycle_echo == self.k % CYCLE_COUNTER_MODULO

    def compute(self) -> BrakeCommand:
        """The next command (its cycle counter is set when it is sent)."""
        est = self.estimator
        reply = self.reply
        if reply is not None:
            dt = None if self._k_sample is None else self._sample_interval_s(self._k_sample, reply.sample_time_us)
            slip = est.update(reply.wheel_count, reply.road_count, dt)
            self._k_sample, self._sample_time_us = self.k, reply.sample_time_us
            self.supervisor.note_counts(reply.wheel_count, reply.road_count, est.wheel.counter_bits)
        else:
            self.replies.missed()
            slip = est.coast((self.k - self._k_sample) * self.period_s) if self._k_sample is not None else est.slip
        sup = self.supervisor
        sup.note_reply(reply is not None)
        if self._threshold_mismatch:
            sup.fail(FaultKind.THRESHOLDS, self._threshold_mismatch)
        request = sup.step(self.k, est.road_speed_mps, self.fw_state, self._status_fresh, self._thresholds_checked)
        ex = self.config.experiment
        braking_s = sup.seconds_braking(self.k, self.period_s)
        self.slip_ref = ex.slip_ref_at(braking_s)
        self.slip = slip
        if self.program is not None:
            request, brake, drive = self._program_step(request, braking_s, slip)
        else:
            brake, drive = self._abs_step(braking_s, slip)
        self.command = BrakeCommand(request, 0, brake, drive)
        self._k_computed = self.k
        if not self._duty_in_range(brake):
            self.force_safe(FaultKind.BAD_DUTY,
                            f"controller produced brake duty {brake!r}, outside [0, {self.brake_clamp:g}]")
        elif sup.phase is Phase.FAULT and self.fault_cycle is None:
            self.fault_cycle = self.k
        return self.command

    def _abs_step(self, braking_s: float, slip: float) -> tuple[float, float]:
        """(brake, drive) of the ABS experiment: the slip controller while braking."""
        est, ex, phase = self.estimator, self.config.experiment, self.supervisor.phase
        brake = drive = 0.0
        if phase is Phase.ABS:
            brake = self.controller.update(self.slip_ref, slip, est.slip_rate_per_s, est.road_speed_mps,
                                           self.k - self._k_computed)
            if self.fw_state is FirmwareState.SPIN_UP:
                drive = ex.drive_duty  # the firmware switches the drive off at its own threshold
        elif phase is Phase.SPIN_UP:
            drive = ex.drive_duty
        elif phase is Phase.FULL_BRAKE:
            brake = self.brake_clamp
        return brake, drive

    def _program_step(self, request: Request, braking_s: float, slip: float) -> tuple[Request, float, float]:
        """(request, brake, drive) of an identification program (abs_hil/safety/programs.py)."""
        program, sup = self.program, self.supervisor
        assert program is not None  # the caller's branch
        full = self.config.experiment.drive_duty
        brake = drive = 0.0
        if sup.phase is Phase.ABS:
            sup.note_slip(slip)
            duty = program.brake_duty(braking_s, slip, sup.runs_completed)
            if duty is COAST:
                sup.coast()
                return Request.RELEASE, 0.0, 0.0
            brake = min(duty, self.brake_clamp)
            if self.fw_state is FirmwareState.SPIN_UP:  # the firmware switches the drive off at its threshold
                drive = program.drive_duty(sup.seconds_spinning_up(self.k, self.period_s), full)
        elif sup.phase is Phase.SPIN_UP:
            drive = program.drive_duty(sup.seconds_spinning_up(self.k, self.period_s), full)
        elif sup.phase is Phase.FULL_BRAKE:
            brake = self.brake_clamp
        return request, brake, drive

    def _duty_in_range(self, brake: float) -> bool:
        """The range check of every brake duty before it is encoded: [0, clamp]; NaN is not."""
        return 0.0 <= brake <= self.brake_clamp

    def _check_thresholds(self, reported: RigThresholds) -> str:
        """'' when the firmware's thresholds are the experiment's and its own limits are at
        least as safe as the controller's, else what is wrong.

        The limits are judged one-sided, within one step of their signal (the DBC's
        resolution, which the reported value is rounded to): a rig whose brake clamp is
        above the controller's, or whose overspeed trip is at or below the controller's
        overspeed limit, could do what the controller means never to happen.
        """
        ex, r2 = self.config.experiment, self.config.estimator.road_radius_m
        for name, fw_radps, kmh in (("spin-up", reported.spin_up_speed_radps, ex.spin_up_speed_kmh),
                                    ("minimum", reported.min_speed_radps, ex.min_speed_kmh)):
            # The firmware applies a threshold as whole counts per window and reports it in
            # steps of the signal: within THRESHOLD_TOLERANCE_RADPS of the speed asked for.
            expected = kmh * KMH / r2
            if abs(fw_radps - expected) > THRESHOLD_TOLERANCE_RADPS:
                return (f"the firmware's {name} speed threshold is {fw_radps * r2 / KMH:.1f} km/h, "
                        f"the experiment expects {kmh:g} km/h")
        step = RIG_THRESHOLDS.resolution
        if reported.brake_duty_clamp > self.brake_clamp + step["brake_duty_clamp"]:
            return (f"the rig's brake duty clamp is {reported.brake_duty_clamp:.3f}, above the controller's "
                    f"{self.brake_clamp:g} (controller.brake.duty_clamp): a rig must clamp at least as hard")
        overspeed_radps = ex.overspeed_kmh * KMH / r2
        if reported.overspeed_limit_radps < overspeed_radps + step["overspeed_limit_radps"]:
            return (f"the rig's overspeed trip is {reported.overspeed_limit_radps * r2 / KMH:.1f} km/h, at or below "
                    f"the controller's overspeed limit {ex.overspeed_kmh:g} km/h (experiment.overspeed_kmh): the rig "
                    "must trip above it")
        return ""

    def _sample_interval_s(self, k_sample: int, sample_time_us: int) -> float:
        """Time since the last sample: whole periods by cycle count, the rest from SampleTime.

        SampleTime wraps every SAMPLE_TIME_MODULO_US (4096 us); taking the interval nearest
        to n periods resolves the wrap for any transport jitter below half of that.
        """
        nominal_us = (self.k - k_sample) * self.period_s * 1e6
        wrap = SAMPLE_TIME_MODULO_US
        delta = (sample_time_us - self._sample_time_us - nominal_us) % wrap
        return (nominal_us + (delta - wrap if delta >= wrap // 2 else delta)) * 1e-6

    def force_safe(self, kind: FaultKind, detail: str) -> None:
        """Latch FAULT and replace the next command by the safe one (drive off, brake released)."""
        self.supervisor.fail(kind, detail)
        self.command = SAFE_COMMAND
        if self.fault_cycle is None:
            self.fault_cycle = self.k

    @property
    def bad_frames(self) -> int:
        """Frames rejected by the receivers (length, CRC, value, sequence, stale)."""
        return self.replies.rejected + self.statuses.rejected + self.thresholds.rejected + self.timing.rejected

