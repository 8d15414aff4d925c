"""The 1 ms HIL loop: each cycle k, wait for t_k, send the command ControlCycle.begin gives
for k, collect frames until WheelEncoders(k) or the reply deadline, compute the next
command, publish the cycle's row to the telemetry rings. Every decision is ControlCycle's;
the loop does no other I/O. When it raises, its safe stop sends the safe command.
"""

from __future__ import annotations

import logging
import time
import traceback
from pathlib import Path

import can

from abs_hil.records.frame_rows import EXTENDED_ID_FLAG
from abs_hil.records.rows import LATE_WAKE_US, HilRow, controller_fields
from abs_hil.runtime.clocks import CycleClock, LockstepClock
from abs_hil.runtime.telemetry import Telemetry
from abs_hil.safety.cycle import ControlCycle
from abs_hil.safety.safe_stop import SafeStop, send_safe_commands
from abs_hil.safety.supervisor import Phase
from firmware_protocol.bus import discard_queued
from firmware_protocol.codec import BRAKE_COMMAND, WHEEL_ENCODERS, E2ESender, FrameError
from firmware_protocol.contract import CYCLE_COUNTER_MODULO

# The reply wait blocks until this long before its deadline, then polls: a blocking recv
# overshoots its timeout by 50-200 us here, which would eat the compute budget.
REPLY_POLL_S = 150e-6
MAX_READS_PAST_DEADLINE = 64  # lockstep: frames read from the queue once the wait is over
INTERNAL_ERROR_FILE = "internal_error.txt"  # the traceback of an error that ended the loop
# A child of the run's logger: `quiet(hil.LOG)` (bench, soak) quiets the loop too.
LOG = logging.getLogger("abs_hil.runtime.hil.loop")


class HilLoop:
    """Wait, send, collect, compute, publish: one cycle a period until ControlCycle is
    finished. The clock owns time (cf. openpilot's Ratekeeper), ControlCycle every
    decision; the loop only moves frames and records."""

    def __init__(self, bus: can.BusABC, clock: CycleClock | LockstepClock, cycle: ControlCycle,
                 telemetry: Telemetry, stop: dict):
        self.bus, self.clock, self.cycle, self.telemetry, self.stop = bus, clock, cycle, telemetry, stop
        self.sender = E2ESender(BRAKE_COMMAND)
        self.late = 0
        self.queued = 0
        self.safe_stop: SafeStop | None = None
        self.internal_error: dict | None = None

    def run(self) -> None:
        bus, clock, cycle, stop = self.bus, self.clock, self.cycle, self.stop
        sender = self.sender
        cmd_id, reply_id = BRAKE_COMMAND.frame_id, WHEEL_ENCODERS.frame_id
        now, cpu = time.monotonic, time.process_time
        recv, send = bus.recv, bus.send
        frame, row = self.telemetry.frame, self.telemetry.row
        poll = REPLY_POLL_S
        discards_late = clock.discards_late_replies
        self.queued = discard_queued(bus)  # sent while this process started up: not this run's
        if self.queued:
            LOG.info("abs-hil: %d frames queued before the first cycle, read off and not used", self.queued)
        data = b""
        # Each cycle counter's last command: a bus that echoes ours (python-can's own
        # udp_multicast with hop_limit 0, where the kernel filter of firmware_protocol/udp_bus.py
        # is missing)
        # delivers an echo cycles late after the loop overran (it reads nothing then); none
        # is another's.
        sent_by_counter = [b""] * CYCLE_COUNTER_MODULO
        while True:
            # wait
            k = clock.k
            lateness = clock.wait()
            if lateness * 1e6 > LATE_WAKE_US:
                self.late += 1
            # send: a signal during start-up makes even the first command the safe one
            stop_signal = stop["signal"] or 0
            counter = k % CYCLE_COUNTER_MODULO
            data = sender.encode(cycle.begin(k, stop_signal)._replace(cycle_counter=counter))
            sent_by_counter[counter] = data
            t_sent = now()
            send(can.Message(arbitration_id=cmd_id, data=data, is_extended_id=False))
            frame(t_sent, cmd_id, data, False)
            # collect
            deadline = clock.reply_deadline(t_sent)
            t_reply = None
            late_frame = False
            reads_past_deadline = 0
            while True:
                remaining = deadline - now()
                if remaining <= 0.0:
                    # Realtime: the deadline ends the wait. Lockstep has no time to be late by:
                    # what is queued is read (the in-process emulator answers inside send(),
                    # and a slow moment must not lose that), up to a bound against a flood.
                    if discards_late or reads_past_deadline >= MAX_READS_PAST_DEADLINE:
                        break
                    reads_past_deadline += 1
                msg = recv(remaining - poll if remaining > poll else 0.0)
                if msg is None:
                    if remaining <= 0.0:
                        break
                    continue
                fid = msg.arbitration_id
                payload = bytes(msg.data)
                if msg.is_extended_id:
                    fid |= EXTENDED_ID_FLAG  # never one of the contract's: counted as foreign
                elif fid == cmd_id and (payload == data or _sent_here(payload, sent_by_counter)):
                    continue  # our own frame, echoed back by a bus that does (another's is a fault)
                t_rx = now()
                frame(t_rx, fid, payload, True, msg.timestamp)
                if discards_late and t_rx > deadline and fid == reply_id:
                    cycle.on_late_frame()  # a reply read after the deadline (the loop was held up): not used
                    late_frame = True
                    continue
                if cycle.on_frame(fid, payload):
                    t_reply = t_rx
                    break
            # compute
            t_compute = now()
            cycle.compute()
            compute_us = (now() - t_compute) * 1e6
            # publish
            row(trace_row(cycle, k, lateness, t_reply - t_sent if t_reply else -1e-6, compute_us, self.late,
                           clock.missed_total, late_frame, stop_signal, cpu()))
            if cycle.finished:
                return
            clock.advance()

    def stop_on_error(self, exc: BaseException, run_dir: Path) -> None:
        """The loop raised: the safe command first (safe_stop), then FAULT (INTERNAL) and the
        account of it: describing the error reads source files, milliseconds. Never raises."""
        k = self.clock.k
        frame = self.telemetry.frame
        self.safe_stop = send_safe_commands(self.bus, k + 1, self.sender.counter,
                                            lambda t, data: frame(t, BRAKE_COMMAND.frame_id, data, False))
        where = _innermost(exc)
        self.internal_error = {"cycle": k, "type": type(exc).__name__, "message": str(exc), "at": where,
                               "traceback_file": INTERNAL_ERROR_FILE}
        try:
            self.cycle.fail_internal(f"internal error in cycle {k}: {type(exc).__name__}: {exc} (at {where}; "
                                     f"traceback in {INTERNAL_ERROR_FILE})")
        except Exception:
            pass
        try:
            (run_dir / INTERNAL_ERROR_FILE).write_text("".join(traceback.format_exception(exc)))
        except OSError:
            self.internal_error["traceback_file"] = None

    def stats(self) -> dict:
        clock = self.clock
        return {"cycles": clock.k + 1, "missed_cycles": clock.missed_total, "late_cycles": self.late,
                "queued_before_start": self.queued, "t0_unix_s": clock.t0_unix_s}


def _sent_here(payload: bytes, sent_by_counter: list[bytes]) -> bool:
    """Whether a BrakeCommand read from the bus is one this loop sent, by its cycle counter."""
    try:
        return payload == sent_by_counter[BRAKE_COMMAND.decode(payload).cycle_counter]
    except FrameError:
        return False


def _innermost(exc: BaseException) -> str:
    """Where an exception was raised: file:line in function, of its innermost frame."""
    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return "unknown"
    last = frames[-1]
    return f"{Path(last.filename).name}:{last.lineno} in {last.name}"


def trace_row(cycle: ControlCycle, k: int, lateness_s: float, rtt_s: float, compute_us: float, late: int,
               missed: int, late_frame: bool, stop_signal: int, cpu_s: float) -> tuple[float, ...]:
    est, cmd, reply = cycle.estimator, cycle.command, cycle.reply
    return HilRow(k, k * cycle.period_s, cycle.supervisor.phase, -1 if cycle.fw_state is None else cycle.fw_state,
                  cmd.request, reply is not None, reply.wheel_count if reply else -1,
                  reply.road_count if reply else -1, est.road_speed_mps, est.wheel_speed_mps, cycle.slip,
                  cycle.slip_ref, cmd.brake_duty, cmd.drive_duty, lateness_s * 1e6, rtt_s * 1e6, compute_us, late,
                  missed, cycle.bad_frames + cycle.late_frames, late_frame, stop_signal, cpu_s,
                  *controller_fields(cycle.controller, cycle.supervisor.phase is Phase.ABS))
