"""`rig-sim`: the emulator process on the bus, running the rig's firmware core.

The firmware core (firmware/core/abs_rig_fw.c, or its Python twin) decides everything a
rig's firmware decides; this is the hardware around it: the bus, the 1 ms timer, the clock
in microseconds, the encoders and the physics they read (rig_sim/hardware.py), and the
faults injected on the wire. Every call reaches the core in time order.

realtime: a 1 ms firmware tick on the host's monotonic clock integrates the physics; a
BrakeCommand is handed to the core as it arrives, after the ticks due before it, with the
encoders sampled at its arrival, and the core's reply is sent at once.
lockstep: the physics advances exactly one period per cycle of BrakeCommand received
(by its CycleCounter), nothing depends on the wall clock, and a run repeats bit for bit.
"""

from __future__ import annotations

import dataclasses
import gc
import heapq
import json
import logging
import math
import os
import resource
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can

from firmware_protocol.bus import open_bus
from firmware_protocol.bus_lock import BusLock
from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS, RIG_THRESHOLDS, RIG_TIMING, WHEEL_ENCODERS
from firmware_protocol.contract import (
    COMMAND_MAX_STEP,
    CYCLE_COUNTER_MODULO,
    FIRMWARE_REPLY_BUDGET_US,
    PERIOD_S,
    WATCHDOG_TIMEOUT_S,
)
from firmware_protocol.files import write_text_atomic
from firmware_protocol.frames import FirmwareState
from firmware_protocol.process import READY
from firmware_protocol.realtime import RealtimeConfig, apply, release
from firmware_protocol.run_files import EMULATOR_JSON, TRUTH_CSV

from .config import EmulatorConfig
from .faults import FaultInjector
from .firmware_core import FirmwareCore, Output
from .hardware import RigHardware
from .live_truth import LiveTruth
from .truth import ROAD_INDEX, TruthRow, TruthTrace

LOG = logging.getLogger(__name__)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
PARENT_CHECK_TICKS = 500
# Lockstep has no clock of its own: after this much silence on the wall clock (longer than
# any pause of a lockstep controller) the firmware's time moves on by a watchdog and a tick,
# as a rig's would while nobody talks to it, so that the next controller starts a new session.
LOCKSTEP_SESSION_GAP_S = 1.0
LOCKSTEP_GAP_TICKS = round(WATCHDOG_TIMEOUT_S / PERIOD_S) + 2
TICK_SLACK_S = 0.0009
WINDING_DOWN_S = WATCHDOG_TIMEOUT_S + 2 * RIG_STATUS.cycle_time_s  # of the firmware's clock
WINDING_DOWN_WALL_MAX_S = 1.0  # ... and at most this of the wall clock, an emulator far behind
U32 = 0xFFFFFFFF


def firmware_core(config: EmulatorConfig) -> FirmwareCore:
    """The core the config names, with its limits (a CFirmwareCore has the same interface)."""
    if config.firmware == "c":
        from .firmware_c import CFirmwareCore
        return CFirmwareCore(config.limits())  # type: ignore[return-value]  # the same interface
    return FirmwareCore(config.limits())


def time_us(t_s: float) -> int:
    """The hardware's microsecond clock (32 bits, wrapping) at firmware time t_s."""
    return round(t_s * 1e6) & U32


class Emulator:
    def __init__(self, config: EmulatorConfig, out_dir: Path | None = None, duration_s: float | None = None,
                 on_ready: Callable[[str], None] | None = None, parent_pid: int | None = None,
                 live: LiveTruth | None = None, realtime: RealtimeConfig | None = None) -> None:
        self.config = config
        self.scheduling = realtime  # set for the firmware's loop alone, after every start-up cost
        self.live = live  # the truth streamed into the controller's recording as it is made
        self.live_stats: dict | None = None
        self.parent_pid = parent_pid
        self.out_dir = out_dir
        self.duration_s = duration_s
        # The start handshake (firmware_protocol/process.py): its first stdout line.
        self.on_ready: Callable[[str], None] = on_ready or (lambda line: print(line, flush=True))
        self.core = firmware_core(config)
        self.hw = RigHardware(config)
        self.state = FirmwareState.IDLE   # the core's, after its last call
        self.faults = FaultInjector(config.faults)
        self.truth = TruthTrace()
        self.reply_delay_max_us = 0
        self._reply_latency_us = math.nan
        # What the two clocks do differently, decided once. Realtime: fault delays are queued
        # on the wall clock. Lockstep: nothing waits or reads the wall clock, so a run repeats
        # byte for byte (CPU time, a realtime figure, is nan).
        self._wall_clock = wall_clock = config.clock == "realtime"
        self._cpu_s = time.process_time if wall_clock else (lambda: math.nan)
        self._t0 = 0.0
        self.last_cycle: int | None = None   # of the last command the core took (lockstep's time) ...
        self._last_cycle_tick = 0            # ... and the tick it came at
        self._last_accept_wall = time.monotonic()
        self.ticks = 0
        self.late_ticks = 0
        self.replies = 0
        self.replies_over_budget = 0  # queued later than FIRMWARE_REPLY_BUDGET_US after the command arrived
        self.other_frames = 0
        self.frames_read = 0   # everything the bus delivered (SocketCAN: only BrakeCommand, kernel-filtered)
        self._pending: list[tuple[float, int, int, bytes]] = []  # (due, seq, id, data)
        self._seq = 0
        self._stop = False
        self._stop_at = 0.0     # the wall clock when the stop was asked ...
        self._stop_at_fw_s = 0.0  # ... and the firmware's
        self.send_failures = 0
        self._last_send_report = 0.0

    # -- process --------------------------------------------------------------------------
    def request_stop(self, *_args: object) -> None:
        if not self._stop:
            self._stop_at, self._stop_at_fw_s = time.monotonic(), self.ticks * PERIOD_S
        self._stop = True

    def _winding_down(self) -> bool:
        """Realtime, asked to stop while spinning up or braking: go on, as the rig would, until
        the firmware is out of its active states (the last RELEASE taken, or its watchdog),
        at most a watchdog and two status periods; so that its truth shows how the rig ended.
        Of the firmware's own clock: an emulator held off its CPU catches its ticks up, and a
        wall-clock bound ended one still braking (rig ended in SPIN_UP, CI, 2026-12-22)."""
        return (self.state in _ACTIVE and self.ticks * PERIOD_S - self._stop_at_fw_s < WINDING_DOWN_S
                and time.monotonic() - self._stop_at < WINDING_DOWN_WALL_MAX_S)

    def run(self) -> int:
        in_main = threading.current_thread() is threading.main_thread()
        previous = {s: signal.signal(s, self.request_stop) for s in STOP_SIGNALS} if in_main else {}
        self.open()
        try:
            if in_main:
                gc.collect()
                gc.freeze()
                gc.disable()  # no collector pauses while answering commands
            # Not before: imports and start-up at FIFO priority held a normal-priority loop
            # off its CPU for 30-70 ms in every run's first second.
            for line in apply(self.scheduling) if self.scheduling else ():
                LOG.info("rig-sim realtime: %s", line)
            if self._wall_clock:
                self._run_realtime()
            else:
                self._run_lockstep()
        finally:
            if self.scheduling:
                release(self.scheduling)
            gc.enable()
            self.close()
            for s, handler in previous.items():
                signal.signal(s, handler)
        return 0

    def open(self) -> None:
        """Join the bus and say READY; run() or a caller that hands it frames
        (on_lockstep_frame) follows, and close() ends it."""
        self._lock = BusLock(self.config.bus, "rig").acquire()
        try:
            self.bus = open_bus(self.config.bus, receive_ids={BRAKE_COMMAND.frame_id})  # SocketCAN: kernel-filtered
        except BaseException:
            self._lock.release()
            raise
        self._cpu0 = resource.getrusage(resource.RUSAGE_SELF)
        self._wall0 = time.monotonic()
        self.on_ready(f"rig-sim {READY}: {self.config.bus.describe()}, clock {self.config.clock}, "
                      f"params {self.config.rig.params}, firmware {self.config.firmware}")

    def close(self) -> None:
        """Leave the bus and write truth.csv and emulator.json."""
        self.bus.shutdown()
        self._lock.release()
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        self.cpu_s = (cpu1.ru_utime + cpu1.ru_stime) - (self._cpu0.ru_utime + self._cpu0.ru_stime)
        self.wall_s = time.monotonic() - self._wall0
        self.live_stats = self.live.close() if self.live is not None else None
        self._write_outputs()

    # -- realtime -----------------------------------------------------------------------
    def _run_realtime(self) -> None:
        bus = self.bus
        clock = time.monotonic
        t0 = self._t0 = clock()
        wall_minus_mono = time.time() - clock()  # to read the kernel's receive stamps on this clock
        catching_up = False  # a command read well after its arrival: others may be queued behind it
        while not self._stop or self._winding_down():
            # A due tick waits up to TICK_SLACK_S for the next command, so that one wake-up
            # a period answers the command and then runs the tick: the reply comes first.
            wake = (self.ticks + 1) * PERIOD_S + TICK_SLACK_S
            if self._pending and self._pending[0][0] < wake:
                wake = self._pending[0][0]
            timeout = 0.0 if catching_up else wake - (clock() - t0)
            msg = bus.recv(timeout if timeout > 0 else 0.0)
            now = clock() - t0
            if msg is None:
                catching_up = False  # the queue is drained
            else:
                self.frames_read += 1
                # A frame counts from when it reached the rig (the kernel's receive stamp),
                # not from when this process got the CPU to read it: after a stall of the
                # emulator, the frames queued meanwhile are read with their own times before
                # the clock moves on, as a firmware that takes them by interrupt would, so
                # its watchdog does not trip on commands that did arrive.
                received = min(msg.timestamp - wall_minus_mono - t0, now) if msg.timestamp else now
                arrival = max(received, self.hw.time_s)  # the firmware cannot act before the time it has reached
                catching_up = now - arrival > PERIOD_S
                # Its reply's latency counts from the kernel's stamp: this process's own
                # wake-up delay, after the frame had come, is part of it.
                if self._for_core(msg) and self._tick_then_frame(msg, arrival, received, now):
                    return
            self._send_due(now)
            if not catching_up and self._run_ticks_to(now, now):
                return

    def _tick_then_frame(self, msg: can.Message, arrival: float, received: float, now: float) -> bool:
        """Realtime: the ticks due before the frame's arrival, then the frame; True at the run's end.

        The core gets them in time order. When one tick is due (the usual case: a due tick
        waits for the command), the core's tick and the frame are both taken on counts
        extrapolated from the physics' last instant, and the reply is sent before the
        physics, the truth row and the frames of that tick are done: so the reply waits for
        two calls of the core, not for a physics step and a truth row."""
        tick = (self.ticks + 1) * PERIOD_S
        if arrival >= tick + PERIOD_S - 1e-9 or arrival < tick - 1e-9:
            if self._run_ticks_to(arrival, now):  # none due, or a catch-up of several
                return True
            self.hw.advance_to(arrival)
            self._on_frame(msg, arrival, received)
            return False
        if now - tick > PERIOD_S:
            self.late_ticks += 1
        hw = self.hw
        tick_out = self.core.tick(time_us(tick), *hw.counts(tick))
        frame_out = self._frame_to_core(msg, arrival, received)
        hw.advance_to(tick)
        hw.tick()
        self._after_tick(tick, tick_out)
        hw.advance_to(arrival)
        if frame_out is not None:
            self._set_outputs(frame_out)
        return self.duration_s is not None and self.ticks * PERIOD_S >= self.duration_s - 1e-9

    def _run_ticks_to(self, t: float, now: float | None = None) -> bool:
        """The firmware ticks due by t (now: the wall-clock time, to count late ticks);
        True once the run's duration is reached."""
        while t >= (tick := (self.ticks + 1) * PERIOD_S) - 1e-9:
            if now is not None and now - tick > PERIOD_S:
                self.late_ticks += 1
            self.hw.advance_to(tick)
            self._tick(tick)
            if self.duration_s is not None and self.ticks * PERIOD_S >= self.duration_s - 1e-9:
                return True
        return False

    # -- lockstep -----------------------------------------------------------------------
    def _run_lockstep(self) -> None:
        recv = self.bus.recv
        while not self._stop:
            msg = recv(0.05)
            if msg is None:
                self._check_parent()
                self._lockstep_silence()
            elif self.on_lockstep_frame(msg):
                break

    def _lockstep_silence(self) -> None:
        """A long silence: the firmware's clock moves on by a watchdog and a tick (once)."""
        if self.last_cycle is not None and time.monotonic() - self._last_accept_wall > LOCKSTEP_SESSION_GAP_S:
            self._run_ticks_to(self.hw.time_s + LOCKSTEP_GAP_TICKS * PERIOD_S)
            self.last_cycle = None

    def on_lockstep_frame(self, msg: can.Message) -> bool:
        """One frame read in lockstep; True once the run's duration is reached."""
        self.frames_read += 1
        if not self._for_core(msg):
            return False
        # A command's time is set by its CycleCounter, counted from the last command the core
        # took (stall and drop windows use it): the ticks up to it run first.
        step = self._periods_to(bytes(msg.data))
        t_cmd = max(self._last_cycle_tick + step if step else 0, self.ticks) * PERIOD_S
        if self._run_ticks_to(t_cmd):
            return True
        self.hw.advance_to(t_cmd)
        self._on_frame(msg, t_cmd, t_cmd)
        return self.duration_s is not None and self.hw.time_s >= self.duration_s

    def _periods_to(self, data: bytes) -> int:
        """Periods from the last command the core took to this one: 0 if it cannot be read or
        is not ahead by 1..COMMAND_MAX_STEP (the core will not take it; time stays)."""
        if self.last_cycle is None or len(data) != BRAKE_COMMAND.length or not BRAKE_COMMAND.crc_ok(data):
            return 0
        step = (BRAKE_COMMAND.unpack_raw(data)[1] - self.last_cycle) % CYCLE_COUNTER_MODULO
        return step if step <= COMMAND_MAX_STEP else 0

    # -- shared -------------------------------------------------------------------------
    def _for_core(self, msg: can.Message) -> bool:
        """The frames the board's CAN filter passes to the core: every 11-bit frame but the
        rig's own (the host-local bus loops them back); an extended one is counted here."""
        if msg.is_extended_id:
            self.other_frames += 1
            return False
        return msg.arbitration_id not in _OWN_IDS

    def _on_frame(self, msg: can.Message, t: float, received_s: float) -> None:
        """A frame at firmware time t, the physics integrated up to it."""
        out = self._frame_to_core(msg, t, received_s)
        if out is not None:
            self._set_outputs(out)

    def _frame_to_core(self, msg: can.Message, t: float, received_s: float) -> Output | None:
        """A frame that arrived at firmware time t, received (the kernel's stamp) at
        received_s, handed to the core with the encoders sampled at t (extrapolated from the
        last integrated instant, normally at most about a period back); its reply goes at
        once. The core's answer, or None for a frame lost before it (a fault)."""
        faults = self.faults
        if msg.arbitration_id == BRAKE_COMMAND.frame_id and (faults.stalled(t) or faults.drop_incoming(t)):
            return None
        glitch, (jitter_wheel, jitter_road) = faults.glitch(t), faults.jitter()  # the reply's sample only
        wheel, road = self.hw.counts(t, glitch + jitter_wheel, jitter_road)
        out = self.core.on_frame(msg.arbitration_id, bytes(msg.data), time_us(t), wheel, road)
        if msg.arbitration_id != BRAKE_COMMAND.frame_id:
            self.other_frames += 1
        if out.frames:  # a reply: the core took the command
            self._send_frames(out, t)
            self._note_reply(self._reply_latency_us_since(received_s))
            self.last_cycle = WHEEL_ENCODERS.unpack_raw(out.frames[0][1])[0]
            self._last_cycle_tick = self.ticks
            self._last_accept_wall = time.monotonic()
        return out

    def _set_outputs(self, out: Output) -> None:
        self.state = out.state
        self.hw.set_outputs(out.brake_pwm, out.drive_pwm, out.state)

    def _reply_latency_us_since(self, received_s: float) -> int:
        """Command received (the kernel's stamp) to reply sent, on the firmware's clock (0 in
        lockstep: no clock)."""
        return min(round((time.monotonic() - self._t0 - received_s) * 1e6), 65535) if self._wall_clock else 0

    def _note_reply(self, delay_us: int) -> None:
        self.replies += 1
        self.replies_over_budget += delay_us > FIRMWARE_REPLY_BUDGET_US
        self._reply_latency_us = delay_us
        self.reply_delay_max_us = max(self.reply_delay_max_us, delay_us)
        self.core.note_reply_delay(delay_us)

    def _check_parent(self) -> None:
        """A child emulator stops once the process that started it is gone, in realtime only
        after its watchdog has taken the rig out of an active state (a controller killed
        mid-brake must still find the rig SAFE, as a real rig would be)."""
        if self.parent_pid is None or os.getppid() == self.parent_pid:
            return
        if self._wall_clock and self.state in _ACTIVE:
            return  # the watchdog trips within 50 ms; a later check stops it
        LOG.warning("rig-sim: the process that started it is gone; stopping")
        self._stop = True

    def _tick(self, t: float) -> None:
        """The firmware's 1 ms tick: the core's, then the truth row, then its frames."""
        self.hw.tick()
        self._after_tick(t, self.core.tick(time_us(t), *self.hw.counts(t)))

    def _after_tick(self, t: float, out: Output) -> None:
        """What follows the core's tick, the physics integrated up to it."""
        self.ticks += 1
        if self.ticks % PARENT_CHECK_TICKS == 0:
            self._check_parent()
        hw = self.hw
        self._set_outputs(out)
        phys = hw.physics
        st = phys.state
        row = TruthRow(
            t, -1 if self.last_cycle is None else self.last_cycle, out.state, ROAD_INDEX[hw.road],
            st.wheel_omega_radps, st.road_omega_radps, phys.slip, st.brake_torque_nm, hw.brake_duty, hw.drive_duty,
            phys.road_speed_mps, phys.road_distance_m, self._reply_latency_us, self._cpu_s())
        self.truth.append(row)
        self._reply_latency_us = math.nan
        if self.live is not None:
            self.live.push(row)  # into a ring: the live-truth process does the Rerun work
        if out.frames and not self.faults.stalled(t):
            self._send_frames(out, t)

    def _send_frames(self, out: Output, t: float) -> None:
        for frame_id, data in out.frames:
            self._send(frame_id, data, t)

    def _send(self, frame_id: int, data: bytes, t: float) -> None:
        for delay, payload in self.faults.outgoing(t, data):
            if delay and self._wall_clock:
                self._seq += 1
                heapq.heappush(self._pending, (t + delay, self._seq, frame_id, payload))
            else:
                self._transmit(frame_id, payload)

    def _send_due(self, now: float) -> None:
        while self._pending and self._pending[0][0] <= now:
            _, _, frame_id, payload = heapq.heappop(self._pending)
            self._transmit(frame_id, payload)

    def _transmit(self, frame_id: int, payload: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False))
        except can.CanError as exc:
            # Counted, and reported at most once a second: a stream of messages to a pipe
            # nobody reads would block the firmware.
            self.send_failures += 1
            now = time.monotonic()
            if now - self._last_send_report >= 1.0:
                self._last_send_report = now
                LOG.warning("rig-sim: send failed (%d so far): %s", self.send_failures, exc)

    def _write_outputs(self) -> None:
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.truth.write_csv(self.out_dir / TRUTH_CSV)
        summary = {
            "clock": self.config.clock, "params": self.config.rig.params, "ticks": self.ticks,
            # The plant, for the ideal stop a run is measured against (rig_sim/ideal.py).
            "plant": {**dataclasses.asdict(self.config.rig), "min_speed_kmh": self.config.thresholds.min_speed_kmh},
            "late_ticks": self.late_ticks, "replies": self.replies,
            "replies_over_budget": self.replies_over_budget, "final_state": self.state.name,
            "firmware": self.config.firmware, "physics": self.hw.physics.engine_used,
            "reply_delay_max_us": self.reply_delay_max_us,
            "bad_frames": self.core.bad_frames, "brake_command_rx": self.core.rx_summary(),
            "other_frames": self.other_frames, "frames_read": self.frames_read, "send_failures": self.send_failures,
            "faults_injected": self.faults.injected, "live_truth": self.live_stats,
            "cpu_s": round(self.cpu_s, 3), "wall_s": round(self.wall_s, 3),
        }
        write_text_atomic(self.out_dir / EMULATOR_JSON, json.dumps(summary, indent=2) + "\n")


_ACTIVE = (FirmwareState.SPIN_UP, FirmwareState.BRAKING, FirmwareState.FULL_BRAKE)
_OWN_IDS = frozenset((WHEEL_ENCODERS.frame_id, RIG_STATUS.frame_id, RIG_TIMING.frame_id, RIG_THRESHOLDS.frame_id))
