"""`abs-hil replay DIR`: the recorded sensor frames through the controller, offline.

The loop logs every frame it sends and reads, in the order it handled them, so each
BrakeCommand in can.log opens a cycle and the frames after it are what that cycle read.
Whether a frame came in time is a wall-clock fact, recorded in trace.csv (`late_frame`:
the cycle's last frame was read after the reply deadline, so it is in can.log but was
not used). The
controller rebuilt from the run's config.yaml must then send the same bytes.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import can

from abs_hil.config import HilConfig, load_run_config
from abs_hil.endings import ending_of, ending_of_summary
from abs_hil.records.frame_rows import EXTENDED_ID_FLAG
from abs_hil.records.run_folder import read_summary
from abs_hil.records.trace import read_csv
from abs_hil.safety.cycle import SAFE_COMMAND, ControlCycle
from abs_hil.safety.supervisor import FaultKind
from firmware_protocol.codec import BRAKE_COMMAND, E2ESender
from firmware_protocol.contract import CYCLE_COUNTER_MODULO
from firmware_protocol.run_files import CAN_LOG, TRACE_CSV


@dataclass
class ReplayReport:
    ok: bool
    text: str
    cycles: int = 0    # the cycles replayed with identical commands


def replay_run(run_dir: Path) -> ReplayReport:
    cfg = load_run_config(run_dir)
    log_path = run_dir / CAN_LOG
    text = log_path.read_text()
    whole_lines = text[:text.rfind("\n") + 1]  # a last line cut short is not read
    cycles = _cycles(whole_lines)
    if not cycles:
        return ReplayReport(False, f"{log_path}: no BrakeCommand frames to replay")
    summary = _summary(run_dir)
    missing = _missing_frames(whole_lines.count("\n"), summary)
    if whole_lines != text:
        missing = f"it ends mid-line (line {whole_lines.count(chr(10)) + 1})" + (f", and {missing}" if missing else "")
    report = _replay(run_dir, cfg, cycles, summary if not missing else {})  # a cut log's ending is not the run's
    if missing and report.ok:
        return ReplayReport(False, f"replayed {report.cycles} cycles of a run of {summary.get('cycles', '?')}, every "
                                   f"BrakeCommand identical; but {log_path} is not the whole run: {missing}",
                            report.cycles)
    return report


def _replay(run_dir: Path, cfg: HilConfig, cycles: list, summary: dict) -> ReplayReport:
    trace = read_csv(run_dir / TRACE_CSV)
    ks = trace["k"].astype(int)
    late_frame = dict(zip(ks, trace["late_frame"].astype(int), strict=True))
    # The loop's own inputs, as each cycle began with them (no column: a run from before they were recorded).
    stop_signal = dict(zip(ks, trace["stop_signal"].astype(int), strict=True)) if "stop_signal" in trace else {}
    recorded_fault = _recorded_fault(summary)
    internal_at = recorded_fault.get("cycle") if recorded_fault.get("kind") == FaultKind.INTERNAL.value else None
    control = ControlCycle(cfg)
    sender = E2ESender(BRAKE_COMMAND)
    k = None
    after_error = 0
    for n, (recorded, frames) in enumerate(cycles):
        counter = BRAKE_COMMAND.decode(recorded).cycle_counter
        k = counter if k is None else k + (counter - k) % CYCLE_COUNTER_MODULO
        if internal_at is not None and k > internal_at:
            # After an error in the loop, safe_stop's frames: the safe command with valid counters
            # (its E2E counter goes on from wherever the error left the loop's sender).
            control.fail_internal("the run's internal error")
            if not BRAKE_COMMAND.crc_ok(recorded) or BRAKE_COMMAND.decode(recorded)[:4] != \
                    SAFE_COMMAND._replace(cycle_counter=counter)[:4]:
                return ReplayReport(False, f"command {n} (cycle {k}), after the internal error in cycle {internal_at}, "
                                           f"is not the safe command: {BRAKE_COMMAND.decode(recorded)}")
            after_error += 1
            continue
        ours = sender.encode(control.begin(k, stop_signal.get(k, 0))._replace(cycle_counter=counter))
        if ours != recorded:
            return ReplayReport(False, f"command {n} (cycle {k}) differs: recorded {recorded.hex()}, "
                                       f"replayed {ours.hex()} ({BRAKE_COMMAND.decode(recorded)} vs "
                                       f"{BRAKE_COMMAND.decode(ours)})")
        in_time = frames[:-1] if late_frame.get(k, 0) else frames
        for frame_id, data in in_time:
            control.on_frame(frame_id, data)
        if len(in_time) < len(frames):
            control.on_late_frame()
        if k == internal_at:
            control.fail_internal("the run's internal error")  # the loop raised in this cycle, before or in compute
        else:
            control.compute()
    if internal_at is not None and control.supervisor.fault is None:
        control.fail_internal("the run's internal error")  # raised after the last command that went out
    fault = control.supervisor.fault
    replayed_kind = None if fault is None else fault.kind.value
    if recorded_fault and replayed_kind != recorded_fault.get("kind"):
        return ReplayReport(False, f"replayed {len(cycles)} cycles with identical commands, but the replay ended "
                                   f"{replayed_kind or 'without a fault'} where the run ended "
                                   f"{recorded_fault.get('kind')} (summary.json)")
    recorded_ending, replayed_ending = ending_of_summary(summary), ending_of(replayed_kind)
    if recorded_ending is not None and replayed_ending is not recorded_ending:
        return ReplayReport(False, f"replayed {len(cycles)} cycles with identical commands, but the replay ended "
                                   f"{replayed_ending.value} where the run ended {recorded_ending.value} "
                                   "(summary.json)", len(cycles))
    ending = "STOPPED" if replayed_kind is None else f"the fault {replayed_kind}"
    if internal_at is not None:
        return ReplayReport(True, f"replayed {len(cycles) - after_error} cycles: every BrakeCommand identical to the "
                                  f"recording up to the internal error in cycle {internal_at}; the {after_error} "
                                  "commands after it are the safe command", len(cycles) - after_error)
    unchecked = "" if summary else " (no summary.json: neither the ending nor whether can.log is whole was checked)"
    return ReplayReport(True, f"replayed {len(cycles)} cycles: every BrakeCommand identical to the recording, "
                              f"ending in {ending} as the run did{unchecked}", len(cycles))


def _summary(run_dir: Path) -> dict:
    return read_summary(run_dir) or {}


def _missing_frames(lines: int, summary: dict) -> str:
    """'' when can.log holds every frame the run's logger counted, else what is missing."""
    telemetry = summary.get("telemetry") or {}
    if "frames" not in telemetry:
        return "" if not summary else "the run's summary has no frame count (its logger died): it cannot be told"
    if telemetry.get("frames_lost"):
        return f"its logger lost {telemetry['frames_lost']} frames"
    if lines < telemetry["frames"]:
        return f"{lines} of the {telemetry['frames']} frames the run logged"
    return ""


def _recorded_fault(summary: dict) -> dict:
    """summary.json's fault ({} for a run that stopped, or without a summary)."""
    if not summary:
        return {}
    return summary.get("fault") or ({"kind": None} if summary.get("result") == "STOPPED" else {})


def _cycles(log_text: str) -> list[tuple[bytes, list[tuple[int, bytes]]]]:
    cycles: list[tuple[bytes, list[tuple[int, bytes]]]] = []
    for msg in can.CanutilsLogReader(io.StringIO(log_text)):
        data = bytes(msg.data)
        if msg.arbitration_id == BRAKE_COMMAND.frame_id and not msg.is_rx:
            cycles.append((data, []))
        elif cycles:  # as the loop saw it: a 29-bit identifier is flagged, never one of ours
            cycles[-1][1].append((msg.arbitration_id | (EXTENDED_ID_FLAG if msg.is_extended_id else 0), data))
    return cycles
