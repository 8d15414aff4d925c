"""`abs-hil run`: one HIL run's resources, opened and closed in order around the loop.

The bus, the run folder, the telemetry rings and logger, rig-sim as a child
(abs_hil/runtime/emulator_child.py), the real-time setup; then the 1 ms loop (abs_hil/runtime/loop.py);
then run.json and the summary computed from the folder. Whatever ends the loop, the safe
command goes out last: ControlCycle's countdown after STOPPED or a fault, or, when the
loop itself raises, safe_stop.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import json
import logging
import signal
import threading
import uuid
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from types import FrameType
from typing import Protocol

import yaml

from abs_hil.analysis.summary import fallback_summary, summarize
from abs_hil.analysis.summary_text import summary_text
from abs_hil.analysis.verdict import missed_expectations
from abs_hil.exitcodes import EXIT_EXPECTATIONS, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK
from abs_hil.runtime.clocks import CycleClock, LockstepClock
from abs_hil.runtime.dashboard import viewer_warning
from abs_hil.runtime.emulator_child import EmulatorProcess
from abs_hil.runtime.loop import HilLoop
from abs_hil.runtime.rerun_options import RerunOptions
from abs_hil.runtime.run_record import run_record
from abs_hil.runtime.telemetry import Telemetry
from abs_hil.safety.arming import Clearance
from abs_hil.safety.cycle import ControlCycle
from abs_hil.safety.safe_stop import SafeStop
from abs_hil.safety.supervisor import FaultKind
from firmware_protocol.bus import open_bus
from firmware_protocol.bus_lock import BusLock
from firmware_protocol.contract import WATCHDOG_TIMEOUT_S
from firmware_protocol.files import write_text_atomic
from firmware_protocol.realtime import apply, release, under_fifo
from firmware_protocol.run_files import RUN_CONFIG, RUN_RECORD, SUMMARY

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # each ends the run in order: EXIT_INTERRUPTED


class UnwritableRunFolder(RuntimeError):
    """The run folder cannot be created or written (nothing was sent)."""


LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunOutcome:
    """How a run ended, as `run` returns it: what its callers would otherwise read back."""

    code: int       # the process exit code (README: exit codes)
    summary: dict   # summary.json's content, as written
    folder: Path


class RigSide(Protocol):
    """What runs the rig's side of a run: rig-sim as a child (emulator_child.py) or the SIL
    harness's in-process emulator."""

    def stop(self) -> int:
        """Ends it; its exit code."""
        ...


def run(clearance: Clearance, run_dir: Path, emulator: RigSide | None = None, rerun: RerunOptions | None = None,
        telemetry_in_process: bool = False) -> RunOutcome:
    """One HIL run of the config the arm gate cleared (abs_hil.safety.arming.clear), in `run_dir`;
    returns its outcome: the exit code (README: exit codes), the summary it wrote, the folder.

    `emulator`: something with stop() -> exit code that runs the rig side (the SIL harness
    passes an in-process one); by default rig-sim is started when the config says so.
    `telemetry_in_process`: the files are written by a thread of this process, not by a
    logger process (for a lockstep run in one process: abs_hil/runtime/telemetry.py).
    """
    stop: dict[str, int | None] = {"signal": None}

    def on_signal(signum: int, _frame: FrameType | None) -> None:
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


def _run(clearance: Clearance, run_dir: Path, emulator: RigSide | None, rerun: RerunOptions | None,
         stop: dict[str, int | None],
         telemetry_in_process: bool) -> RunOutcome:
    if not isinstance(clearance, Clearance):
        raise TypeError("hil.run takes the arm gate's Clearance (abs_hil.safety.arming.clear), not a bare config")
    cfg = clearance.verify()  # the arm gate's decision, checked again where the bus is opened
    existed = frozenset(p.name for p in run_dir.iterdir()) if run_dir.is_dir() else None
    started = False
    raised: BaseException | None = None
    # Whatever fails, everything opened so far is closed in reverse order: the emulator
    # stops (writing its truth), then the logger drains, then the bus closes.
    with contextlib.ExitStack() as stack:
        stack.enter_context(BusLock(cfg.bus, "controller"))  # first: a bus in use or missing leaves no folder
        bus = stack.enter_context(open_bus(cfg.bus))
        stack.callback(lambda: None if started else _remove_unstarted(run_dir, existed))
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / RUN_CONFIG).write_text(yaml.safe_dump(asdict(cfg), sort_keys=False))
        except OSError as exc:
            raise UnwritableRunFolder(f"cannot write the run folder {run_dir}: {exc.strerror}") from None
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
    telemetry_error = None
    try:
        telemetry.close()
    except Exception as exc:  # the summary is written whatever the logger left
        telemetry_error = f"the logger's statistics cannot be read: {exc}"
    result, code = _result(cycle, loop.safe_stop, bool(cycle.stop_signal or stop["signal"]))
    safe_stop = loop.safe_stop.as_dict() if loop.safe_stop is not None else None
    record = run_record(cycle, loop.stats(), result, emulator_rc, safe_stop,
                        loop.internal_error if safe_stop is not None else None, telemetry_error)
    write_text_atomic(run_dir / RUN_RECORD, json.dumps(record, indent=2) + "\n")
    # From the folder alone, as `abs-hil summarize` computes it again.
    try:
        summary = summarize(run_dir)
    except Exception as exc:  # a run always leaves its summary
        summary = fallback_summary(cfg, run_dir, record, exc)
    write_text_atomic(run_dir / SUMMARY, summary_text(summary))
    if code == EXIT_OK and missed_expectations(summary):
        code = EXIT_EXPECTATIONS  # it stopped as it should, but not as well as its config expects
    if raised is not None and not isinstance(raised, Exception):
        raise raised  # SystemExit and the like go on, once the rig is safe and the summary written
    return RunOutcome(code, summary, run_dir)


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


