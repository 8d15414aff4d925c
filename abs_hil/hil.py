"""`abs-hil run`: the deterministic 1 ms HIL loop against the rig or its emulator.

Each cycle k: wait for t_k, send BrakeCommand(k), read frames until WheelEncoders(k)
or the reply deadline, compute the next command (ControlCycle), hand the cycle's
record to the telemetry rings. The loop does no other I/O.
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
import uuid
from dataclasses import asdict, replace
from pathlib import Path

import can
import yaml

from firmware_protocol.bus import BusUnavailable, discard_queued, open_bus
from firmware_protocol.codec import BRAKE_COMMAND, WHEEL_ENCODERS, E2ESender
from firmware_protocol.contract import CYCLE_COUNTER_MODULO
from firmware_protocol.files import write_text_atomic
from firmware_protocol.process import NotReady, start_ready
from firmware_protocol.realtime import apply, release, under_fifo

from .config import HilConfig
from .cycle import ControlCycle
from .dashboard import live_url, viewer_warning
from .exitcodes import EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK
from .realtime import CycleClock, LockstepClock
from .rows import HilRow, controller_fields
from .summary import hil_summary
from .supervisor import FaultKind, Phase
from .rings import EXTENDED_ID_FLAG
from .telemetry import Telemetry

LATE_US = 100.0            # a wake-up this late counts as a late cycle
SAFE_COMMAND_CYCLES = 5    # the safe command is repeated so a lost frame cannot hide it
# The reply wait blocks until this long before its deadline, then polls: a blocking recv
# overshoots its timeout by 50-200 us here, which would eat the compute budget.
REPLY_POLL_S = 150e-6
MAX_READS_PAST_DEADLINE = 64  # lockstep: frames read from the queue once the wait is over
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # each ends the run in order: exit 3


class RunFolderError(RuntimeError):
    """The run folder cannot be created or written (nothing was sent)."""


class EmulatorConfigError(RuntimeError):
    """rig-sim refused the config it was given (emulator.config), with its one-line reason."""


LOG = logging.getLogger(__name__)
RIG_SIM_EXIT_USAGE = 2  # rig-sim's exit code for a bad config or arguments (rig-sim --help)


def run(cfg: HilConfig, run_dir: Path, emulator=None, rerun: dict | None = None,
        telemetry_in_process: bool = False) -> int:
    """One HIL run in `run_dir`; returns the process exit code (README: exit codes).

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
        return _run(cfg, run_dir, emulator, rerun, stop, telemetry_in_process)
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


def _run(cfg: HilConfig, run_dir: Path, emulator, rerun: dict | None, stop: dict,
         telemetry_in_process: bool) -> int:
    existed = frozenset(p.name for p in run_dir.iterdir()) if run_dir.is_dir() else None
    started = False
    # Whatever fails, everything opened so far is closed in reverse order: the emulator
    # stops (writing its truth), then the logger drains, then the bus closes.
    with contextlib.ExitStack() as stack:
        bus = stack.enter_context(open_bus(cfg.bus))  # first: a missing interface leaves no folder
        stack.callback(lambda: started or _remove_unstarted(run_dir, existed))
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "config.yaml").write_text(yaml.safe_dump(asdict(cfg), sort_keys=False))
        except OSError as exc:
            raise RunFolderError(f"cannot write the run folder {run_dir}: {exc.strerror}") from None
        ex = cfg.experiment
        rerun = dict(rerun or {"mode": "save"},
                     thresholds_kmh={"spin_up_threshold_kmh": ex.spin_up_speed_kmh,
                                     "min_threshold_kmh": ex.min_speed_kmh},
                     sliding_slope_per_s=cfg.controller.sliding_slope_per_s,
                     recording_id=uuid.uuid4().hex)  # shared with the emulator, which logs its truth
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
        warning = viewer_warning(rerun["mode"], cfg.emulator.clock, under_fifo())
        if warning:
            LOG.warning(warning)
        LOG.info("abs-hil: %s, clock %s, controller %s, run folder %s", cfg.bus.describe(), cfg.emulator.clock,
                 cfg.controller.mode, run_dir)
        started = True
        gc.disable()
        try:
            clock = (LockstepClock(cfg.period_s, cfg.emulator.lockstep_reply_timeout_s) if cfg.emulator.clock == "lockstep"
                     else CycleClock(cfg.period_s, cfg.realtime.spin_s))
            loop_stats = _loop(cfg, bus, clock, cycle, telemetry, stop)
        finally:
            gc.enable()
            release(realtime)
    # Closed above; both return what they returned then.
    emulator_rc = emulator.stop() if emulator is not None else None
    telemetry_stats = telemetry.close()
    sup = cycle.supervisor
    if stop["signal"] is not None:
        result, code = f"{sup.fault}; safe command sent", EXIT_INTERRUPTED
    elif sup.fault is not None:
        result, code = f"FAULT: {sup.fault}; safe command sent", EXIT_FAULT
    else:
        result, code = "STOPPED", EXIT_OK
    summary = hil_summary(cfg, run_dir, cycle, loop_stats, telemetry_stats, result, emulator_rc)
    write_text_atomic(run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    return code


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


def _loop(cfg: HilConfig, bus: can.BusABC, clock: CycleClock | LockstepClock, cycle: ControlCycle,
          telemetry: Telemetry, stop: dict) -> dict:
    sender = E2ESender(BRAKE_COMMAND)
    cmd_id, reply_id = BRAKE_COMMAND.frame_id, WHEEL_ENCODERS.frame_id
    now, cpu = time.monotonic, time.process_time
    recv, send = bus.recv, bus.send
    frame, row = telemetry.frame, telemetry.row
    max_k = round(cfg.experiment.max_duration_s / cfg.period_s)
    late = 0
    poll = REPLY_POLL_S
    late_replies = clock.late_replies
    safe_left = SAFE_COMMAND_CYCLES
    queued = discard_queued(bus)  # sent while this process started up: not this run's
    if queued:
        LOG.info("abs-hil: %d frames queued before the first cycle, read off and not used", queued)
    if stop["signal"] is not None:  # during start-up: not even the first RESET (it would clear a SAFE latch)
        cycle.force_safe(FaultKind.INTERRUPTED, f"interrupted by {signal.Signals(stop['signal']).name}")
    while True:
        k = clock.k
        lateness = clock.wait()
        if lateness * 1e6 > LATE_US:
            late += 1
        command = cycle.command
        data = sender.encode(command._replace(cycle_counter=k % CYCLE_COUNTER_MODULO))
        t_sent = now()
        send(can.Message(arbitration_id=cmd_id, data=data, is_extended_id=False))
        frame(t_sent, cmd_id, data, False)
        cycle.begin(k)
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
                if late_replies or reads_past_deadline >= MAX_READS_PAST_DEADLINE:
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
            if late_replies and t_rx > deadline and fid == reply_id:
                cycle.on_late_frame()  # a reply read after the deadline (the loop was held up): not used
                late_frame = True
                continue
            if cycle.on_frame(fid, payload):
                t_reply = t_rx
                break
        t_compute = now()
        cycle.compute()
        compute_us = (now() - t_compute) * 1e6
        if stop["signal"] is not None and cycle.supervisor.phase is not Phase.FAULT:
            cycle.force_safe(FaultKind.INTERRUPTED, f"interrupted by {signal.Signals(stop['signal']).name}")
        row(_trace_row(cycle, k, lateness, t_reply - t_sent if t_reply else -1e-6, compute_us, late,
                       clock.missed_total, late_frame, cpu()))
        if cycle.supervisor.phase is Phase.STOPPED:
            break
        if cycle.supervisor.phase is Phase.FAULT:
            safe_left -= 1
            if safe_left < 0:
                break
        elif k >= max_k:
            cycle.supervisor.fail(FaultKind.TIMEOUT,
                                  f"the run did not reach STOPPED within {cfg.experiment.max_duration_s:g} s")
        cycle.supervisor.note_overruns(clock.advance())
    return {"cycles": clock.k + 1, "missed_cycles": clock.missed_total, "late_cycles": late,
            "queued_before_start": queued, "t0_unix_s": clock.t0_unix_s}


def _trace_row(cycle: ControlCycle, k, lateness_s, rtt_s, compute_us, late, missed, late_frame, cpu_s) -> HilRow:
    est, cmd, reply = cycle.estimator, cycle.command, cycle.reply
    return HilRow(k, k * cycle.period_s, cycle.supervisor.phase, -1 if cycle.fw_state is None else cycle.fw_state,
                  cmd.request, reply is not None, reply.wheel_count if reply else -1,
                  reply.road_count if reply else -1, est.road_speed_mps, est.wheel_speed_mps, cycle.slip,
                  cycle.slip_ref, cmd.brake_duty, cmd.drive_duty, lateness_s * 1e6, rtt_s * 1e6, compute_us, late,
                  missed, cycle.bad_frames + cycle.late_frames, late_frame, cpu_s,
                  *controller_fields(cycle.controller, cycle.supervisor.phase is Phase.ABS))


class EmulatorProcess:
    """rig-sim as a child process on the run's bus, writing its truth into the run folder."""

    def __init__(self, cfg: HilConfig, run_dir: Path, rerun: dict):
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
        if rerun["mode"] != "off":
            cmd += ["--rerun-recording-id", rerun["recording_id"]]
            url = live_url(rerun["mode"], rerun.get("url"))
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
        self.proc.stdout.close()
        return self.proc.returncode
