"""What the loop computes each cycle, from the frames it read to the next command.

Deterministic and free of I/O and wall-clock time: the HIL loop drives it over the bus,
`abs-hil replay` drives it from a recorded can.log and must get the same commands.
"""

from __future__ import annotations

from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS, RIG_THRESHOLDS, RIG_TIMING, WHEEL_ENCODERS
from firmware_protocol.contract import CYCLE_COUNTER_MODULO, KMH, SAMPLE_TIME_MODULO_US
from firmware_protocol.frames import BrakeCommand, FirmwareState, Request
from firmware_protocol.receiver import StreamReceiver

from .config import HilConfig
from .controller import SlipController
from .estimator import SlipEstimator
from .supervisor import REPLY_WINDOW_CYCLES, FaultKind, Limits, Phase, Supervisor


class ControlCycle:
    def __init__(self, config: HilConfig):
        self.config = config
        period = config.period_s
        ex = config.experiment
        self.period_s = period
        self.estimator = SlipEstimator(config.estimator, period, WHEEL_ENCODERS.signal_bits["wheel_count"])
        self.controller = SlipController(config.controller, period)
        self.supervisor = Supervisor(Limits(
            min_speed_mps=ex.min_speed_kmh * KMH, spin_up_mps=ex.spin_up_speed_kmh * KMH,
            overspeed_mps=ex.overspeed_kmh * KMH, max_missed_replies=config.safety.max_missed_replies,
            max_overruns=config.safety.max_overruns,
            status_timeout_cycles=round(config.safety.status_timeout_s / period),
            min_replies_per_window=round(config.safety.min_reply_share * REPLY_WINDOW_CYCLES)), repeat=ex.repeat)
        self.replies = StreamReceiver(WHEEL_ENCODERS, is_current=self._answers_this_cycle)
        # The slower frames are fresh by their own time or sequence, judged on the cycle clock.
        self.statuses = StreamReceiver(RIG_STATUS, clock=self._time_s)
        self.thresholds = StreamReceiver(RIG_THRESHOLDS, clock=self._time_s)
        self.timing = StreamReceiver(RIG_TIMING, clock=self._time_s)
        self.firmware_reply_delay_max_us = 0
        self.brake_clamp = config.controller.brake.duty_clamp
        self.fw_state: FirmwareState | None = None
        self.late_frames = 0
        self.foreign_frames = 0
        self.k = 0
        self.reply = None
        self._status_fresh = False
        self._k_sample: int | None = None
        self._k_computed = -1   # the cycle of the last compute: a late loop skips some
        self._sample_time_us = 0
        self._threshold_mismatch: str | None = None
        # Outputs of the last compute, for the trace.
        self.slip_ref = 0.0
        self.slip = 0.0
        self.command = BrakeCommand(Request.RESET, 0, 0.0, 0.0)  # the supervisor starts in RESTART

    def begin(self, k: int) -> None:
        self.k = k
        self.reply = None
        self._status_fresh = False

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
                self._status_fresh = True
        elif frame_id == RIG_THRESHOLDS.frame_id:
            reported = self.thresholds.accept(data)
            if reported is not None and self._threshold_mismatch is None:
                self._threshold_mismatch = self._check_thresholds(reported)
        elif frame_id == RIG_TIMING.frame_id:
            timing = self.timing.accept(data)
            if timing is not None:
                self.firmware_reply_delay_max_us = max(self.firmware_reply_delay_max_us, timing.reply_delay_max_us)
        elif frame_id != BRAKE_COMMAND.frame_id:  # our own frames come back on the host-local bus
            self.foreign_frames += 1
        return False

    def on_late_frame(self) -> None:
        """A reply read after the cycle's deadline: counted, never used (its sample time
        would be outside the window the estimator's interval reconstruction assumes)."""
        self.late_frames += 1

    def _time_s(self) -> float:
        return self.k * self.period_s

    def _answers_this_cycle(self, reply) -> bool:
        return reply.cycle_echo == self.k % CYCLE_COUNTER_MODULO

    def compute(self) -> BrakeCommand:
        """The next command (its cycle counter is set when it is sent)."""
        est = self.estimator
        reply = self.reply
        if reply is not None:
            dt = None if self._k_sample is None else self._sample_interval_s(reply.sample_time_us)
            slip = est.update(reply.wheel_count, reply.road_count, dt)
            self._k_sample, self._sample_time_us = self.k, reply.sample_time_us
        else:
            self.replies.missed()
            slip = est.coast((self.k - self._k_sample) * self.period_s) if self._k_sample is not None else est.slip
        sup = self.supervisor
        sup.note_reply(reply is not None)
        if self._threshold_mismatch:
            sup.fail(FaultKind.THRESHOLDS, self._threshold_mismatch)
        request = sup.step(self.k, est.road_speed_mps, self.fw_state, self._status_fresh)
        ex = self.config.experiment
        braking_s = sup.seconds_braking(self.k, self.period_s)
        self.slip_ref = ex.slip_ref if braking_s < ex.step_after_s else ex.slip_ref_stepped
        self.slip = slip
        phase = sup.phase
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
        self.command = BrakeCommand(request, 0, brake, drive)
        self._k_computed = self.k
        if not 0.0 <= brake <= self.brake_clamp:  # NaN included: never sent to the brake
            self.force_safe(FaultKind.BAD_DUTY,
                            f"controller produced brake duty {brake!r}, outside [0, {self.brake_clamp:g}]")
        return self.command

    def _check_thresholds(self, reported) -> str:
        """'' when the firmware's thresholds are the experiment's, else what differs."""
        ex, r2 = self.config.experiment, self.config.estimator.road_radius_m
        for name, fw_radps, kmh in (("spin-up", reported.spin_up_speed_radps, ex.spin_up_speed_kmh),
                                    ("minimum", reported.min_speed_radps, ex.min_speed_kmh)):
            expected = kmh * KMH / r2
            if abs(fw_radps - expected) > 0.01 * expected + 0.1:
                return (f"the firmware's {name} speed threshold is {fw_radps * r2 / KMH:.1f} km/h, "
                        f"the experiment expects {kmh:g} km/h")
        return ""

    def _sample_interval_s(self, sample_time_us: int) -> float:
        """Time since the last sample: whole periods by cycle count, the rest from SampleTime.

        SampleTime wraps every SAMPLE_TIME_MODULO_US (4096 us); taking the interval nearest
        to n periods resolves the wrap for any transport jitter below half of that.
        """
        nominal_us = (self.k - self._k_sample) * self.period_s * 1e6
        wrap = SAMPLE_TIME_MODULO_US
        delta = (sample_time_us - self._sample_time_us - nominal_us) % wrap
        return (nominal_us + (delta - wrap if delta >= wrap // 2 else delta)) * 1e-6

    def force_safe(self, kind: FaultKind, detail: str) -> None:
        """Latch FAULT and replace the next command by the safe one (drive off, brake released)."""
        self.supervisor.fail(kind, detail)
        self.command = BrakeCommand(Request.RELEASE, 0, 0.0, 0.0)

    @property
    def bad_frames(self) -> int:
        """Frames rejected by the receivers (length, CRC, value, sequence, stale)."""
        return self.replies.rejected + self.statuses.rejected + self.thresholds.rejected + self.timing.rejected

    @property
    def done(self) -> bool:
        return self.supervisor.phase in (Phase.STOPPED, Phase.FAULT)

