"""`abs-hil run`: the deterministic 1 ms HIL loop against the rig or its emulator.

Each cycle k (HilLoop): wait for t_k, send the command ControlCycle.begin gives for k,
collect frames until WheelEncoders(k) or the reply deadline, compute the next command,
publish the cycle's record to the telemetry rings. Every decision is ControlCycle's; the
loop does no other I/O. Whatever ends it, the safe command goes out last: ControlCycle's
countdown after STOPPED or a fault, or, when the loop itself raises, safe_stop.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import traceback
import uuid
from dataclasses import asdict, replace
from pathlib import Path

import can
import yaml

from firmware_protocol.bus import BusUnavailable, discard_queued, open_bus
from firmware_protocol.codec import BRAKE_COMMAND, WHEEL_ENCODERS, E2ESender
from firmware_protocol.contract import CYCLE_COUNTER_MODULO, WATCHDOG_TIMEOUT_S
from firmware_protocol.files import write_text_atomic
from firmware_protocol.process import NotReady, start_ready
from firmware_protocol.realtime import apply, release, under_fifo

from .arming import Clearance
from .config import HilConfig
from .cycle import ControlCycle
from .dashboard import live_url, viewer_warning
from .exitcodes import EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK
from .realtime import CycleClock, LockstepClock
from .rerun_options import RerunOptions
from .rings import EXTENDED_ID_FLAG
from .rows import HilRow, controller_fields
from .safe_stop import SafeStop, send_safe_commands
from .summary import fallback_summary, hil_summary
from .supervisor import FaultKind, Phase
from .telemetry import Telemetry

LATE_US = 100.0            # a wake-up this late counts as a late cycle
# The reply wait blocks until this long before its deadline, then polls: a blocking recv
# overshoots its timeout by 50-200 us here, which would eat the compute budget.
REPLY_POLL_S = 150e-6
MAX_READS_PAST_DEADLINE = 64  # lockstep: frames read from the queue once the wait is over
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # each ends the run in order: EXIT_INTERRUPTED
INTERNAL_ERROR_FILE = "internal_error.txt"  # the traceback of an error that ended the loop


class RunFolderError(RuntimeError):
    """The run folder cannot be created or written (nothing was sent)."""


class EmulatorConfigError(RuntimeError):
    """rig-sim refused the config it was given (emulator.config), with its one-line reason."""


LOG = logging.getLogger(__name__)
RIG_SIM_EXIT_USAGE = 2  # rig-sim's exit code for a bad config or arguments (rig-sim --help)


def run(clearance: Clearance, run_dir: Path, emulator=None, rerun: RerunOptions | None = None,
        telemetry_in_process: bool = False) -> int:
    """One HIL run of the config the arm gate cleared (abs_hil.arming.clear), in `run_dir`;
    returns the process exit code (README: exit codes).

    `emulator`: something with stop() -> exit code that runs the rig side (the SIL harness
    passes an in-process one); by default rig-sim is started when the config says so.
    `telemetry_in_process`: the files are written by a thread of this process, not by a
    logger process (for a lockstep run in one process: abs_hil/telemetry.py).
    """
    stop = {"signal": None}

    def on_signal(signum, _frame):
        stop["signal"] = signum

    # From the first moment: a signal during start-up still ends with the safe command,
    # a summary and no child left running.
    in_main = threading.current_thread() is threading.main_thread()
    previous = {s: signal.signal(s, on_signal) for s in STOP_SIGNALS} if in_main else {}
    try:
        return _run(clearance, run_dir, emulator, rerun, stop, telemetry_in_process)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        _release_memory()


def _release_memory() -> None:
    """Give the run's freed heap back to the system: a process that runs one experiment
    after another (soak, bench, a campaign worker) keeps the same size instead of creeping
    up by a few hundred kB a run in the allocator's free lists."""
    gc.collect()
    try:
        ctypes.CDLL(None).malloc_trim(0)  # glibc; elsewhere there is no such call, and no need
    except (OSError, AttributeError):
        pass


def _run(clearance: Clearance, run_dir: Path, emulator, rerun: RerunOptions | None, stop: dict,
         telemetry_in_process: bool) -> int:
    if not isinstance(clearance, Clearance):
        raise TypeError("hil.run takes the arm gate's Clearance (abs_hil.arming.clear), not a bare config")
    cfg = clearance.verify()  # the arm gate's decision, checked again where the bus is opened
    existed = frozenset(p.name for p in run_dir.iterdir()) if run_dir.is_dir() else None
    started = False
    raised: BaseException | None = None
    # Whatever fails, everything opened so far is closed in reverse order: the emulator
    # stops (writing its truth), then the logger drains, then the bus closes.
    with contextlib.ExitStack() as stack:
        bus = stack.enter_context(open_bus(cfg.bus))  # first: a missing interface leaves no folder
        stack.callback(lambda: None if started else _remove_unstarted(run_dir, existed))
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "config.yaml").write_text(yaml.safe_dump(asdict(cfg), sort_keys=False))
        except OSError as exc:
            raise RunFolderError(f"cannot write the run folder {run_dir}: {exc.strerror}") from None
        ex = cfg.experiment
        rerun = (rerun or RerunOptions()).for_run(
            uuid.uuid4().hex, {"spin_up_threshold_kmh": ex.spin_up_speed_kmh, "min_threshold_kmh": ex.min_speed_kmh},
            cfg.controller.sliding_slope_per_s)
        telemetry = stack.enter_context(Telemetry(
            run_dir, cfg.status_line, cfg.bus.channel if cfg.bus.interface == "socketcan" else "can0", rerun=rerun,
            in_process=telemetry_in_process))
        if emulator is None and cfg.emulator.start:
            emulator = EmulatorProcess(cfg, run_dir, rerun)
        if emulator is not None:
            stack.callback(emulator.stop)
        cycle = ControlCycle(cfg)
        realtime = cfg.realtime
        if cfg.emulator.clock == "lockstep":
            # No deadline to keep, and a loop that never sleeps would hold a core at FIFO priority.
            realtime = replace(realtime, sched_fifo_priority=0)
        for line in apply(realtime):
            LOG.info("realtime: %s", line)
        warning = viewer_warning(rerun.mode, cfg.emulator.clock, under_fifo())
        if warning:
            LOG.warning(warning)
        LOG.info("abs-hil: %s, clock %s, controller %s, run folder %s", cfg.bus.describe(), cfg.emulator.clock,
                 cfg.controller.mode, run_dir)
        started = True
        clock = (LockstepClock(cfg.period_s, cfg.emulator.lockstep_reply_timeout_s) if cfg.emulator.clock == "lockstep"
                 else CycleClock(cfg.period_s, cfg.realtime.spin_s))
        loop = HilLoop(bus, clock, cycle, telemetry, stop)
        gc.disable()
        try:
            loop.run()
        except BaseException as exc:  # every way out of the loop ends with the safe command
            raised = exc
            loop.stop_on_error(exc, run_dir)
        finally:
            gc.enable()
            release(realtime)
    # Closed above; both return what they returned then.
    emulator_rc = emulator.stop() if emulator is not None else None
    try:
        telemetry_stats = telemetry.close()
    except Exception as exc:  # noqa: BLE001 - the summary is written whatever the logger left
        telemetry_stats = {"error": f"the logger's statistics cannot be read: {exc}"}
    result, code = _result(cycle, loop.safe_stop, bool(cycle.stop_signal or stop["signal"]))
    try:
        summary = hil_summary(cfg, run_dir, cycle, loop.stats(), telemetry_stats, result, emulator_rc)
    except Exception as exc:  # noqa: BLE001 - a run always leaves its summary
        summary = fallback_summary(cfg, cycle, loop.stats(), telemetry_stats, result, emulator_rc, exc)
    if loop.safe_stop is not None:
        summary["safe_stop"] = loop.safe_stop.as_dict()
        summary["internal_error"] = loop.internal_error
    write_text_atomic(run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    if raised is not None and not isinstance(raised, Exception):
        raise raised  # SystemExit and the like go on, once the rig is safe and the summary written
    return code


def _result(cycle: ControlCycle, safe_stop: SafeStop | None, signalled: bool) -> tuple[str, int]:
    """The run's one-line result and its exit code: 3 whenever a stop signal came (also
    while a fault's or STOPPED's safe commands went out), so that a bench or a soak stops."""
    fault = cycle.supervisor.fault
    interrupted = EXIT_INTERRUPTED if signalled else None
    if fault is None:
        return "STOPPED", interrupted or EXIT_OK
    safe = "safe command sent"
    if safe_stop is not None and safe_stop.sent == 0:
        safe = (f"the safe command could not be sent ({safe_stop.first_error}): the rig's firmware watchdog "
                f"stops it {WATCHDOG_TIMEOUT_S * 1000:.0f} ms after the last command it took")
    if fault.kind is FaultKind.INTERRUPTED:
        return f"{fault}; {safe}", EXIT_INTERRUPTED
    return f"FAULT: {fault}; {safe}", interrupted or EXIT_FAULT


def _remove_unstarted(run_dir: Path, existed: frozenset[str] | None) -> None:
    """A run that never started leaves nothing half-written (the error says why): the files
    it made are removed, and the folder too if it made that."""
    if not run_dir.is_dir():
        return
    for path in run_dir.iterdir():
        if path.name not in (existed or ()) and path.is_file():
            path.unlink()
    if existed is None and not any(run_dir.iterdir()):
        run_dir.rmdir()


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
        while True:
            # wait
            k = clock.k
            lateness = clock.wait()
            if lateness * 1e6 > LATE_US:
                self.late += 1
            # send: a signal during start-up makes even the first command the safe one
            stop_signal = stop["signal"] or 0
            data = sender.encode(cycle.begin(k, stop_signal)._replace(cycle_counter=k % CYCLE_COUNTER_MODULO))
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
                if msg.is_extended_id:
                    fid |= EXTENDED_ID_FLAG  # never one of the contract's: counted as foreign
                elif fid == cmd_id:
                    continue  # our own frame, echoed back by the host-local bus
                payload = bytes(msg.data)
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
        except Exception:  # noqa: BLE001
            pass
        try:
            (run_dir / INTERNAL_ERROR_FILE).write_text("".join(traceback.format_exception(exc)))
        except OSError:
            self.internal_error["traceback_file"] = None

    def stats(self) -> dict:
        clock = self.clock
        return {"cycles": clock.k + 1, "missed_cycles": clock.missed_total, "late_cycles": self.late,
                "queued_before_start": self.queued, "t0_unix_s": clock.t0_unix_s}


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


class EmulatorProcess:
    """rig-sim as a child process on the run's bus, writing its truth into the run folder."""

    def __init__(self, cfg: HilConfig, run_dir: Path, rerun: RerunOptions):
        exe = shutil.which("rig-sim", path=os.path.dirname(sys.executable)) or shutil.which("rig-sim")
        cmd = [exe] if exe else [sys.executable, "-m", "rig_sim.cli"]
        if cfg.emulator.config:
            cmd += ["--config", cfg.emulator.config]
        cmd += ["--interface", cfg.bus.interface, "--channel", cfg.bus.channel, "--clock", cfg.emulator.clock,
                "--out", str(run_dir), "--stop-with-parent"]
        if cfg.bus.interface == "udp_multicast":  # host-local (hop_limit 0): buses differ by port too
            cmd += ["--port", str(cfg.bus.port)]
        # Lockstep has no deadlines: at FIFO, an emulator answering as fast as the loop asks
        # only takes a core from everything else (a realtime run beside one overran).
        if cfg.emulator.fifo_priority and cfg.emulator.clock == "realtime":
            cmd += ["--fifo", str(cfg.emulator.fifo_priority)]
        if cfg.emulator.cpu is not None:
            cmd += ["--cpu", str(cfg.emulator.cpu)]
        if rerun.mode != "off" and rerun.recording_id is not None:
            cmd += ["--rerun-recording-id", rerun.recording_id]
            url = live_url(rerun.mode, rerun.url)
            if url is not None:
                cmd += ["--rerun-url", url]
        # Its messages go to a file: a pipe that nobody drains would block it mid-run. Its own
        # session: a Ctrl-C at the terminal reaches the controller, which stops it after
        # the safe command, as a real rig's firmware would see it.
        self.log_path = run_dir / "emulator.log"
        try:
            with open(self.log_path, "w") as log:
                self.proc = start_ready(cmd, stderr=log, new_session=True)
        except NotReady as exc:
            said = " ".join(f"{exc.output}\n{self.log_path.read_text()}".split())
            if exc.returncode == RIG_SIM_EXIT_USAGE:
                raise EmulatorConfigError(f"the emulator refused its config: {said}") from None
            raise BusUnavailable(f"the emulator did not start: {said}") from None

    def stop(self) -> int:
        """Stop it (again: a no-op) and return its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return self.proc.returncode
