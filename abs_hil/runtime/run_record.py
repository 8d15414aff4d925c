"""run.json: what only the loop knew at the end of a run, taken from its live ControlCycle.
The summary (abs_hil/analysis/summary.py) reads it back beside the run's other files."""

from __future__ import annotations

from abs_hil.endings import ending_of
from abs_hil.provenance import provenance
from abs_hil.safety.cycle import ControlCycle, signal_name


def run_record(cycle: ControlCycle, loop: dict, result: str, emulator_rc: int | None,
               safe_stop: dict | None = None, internal_error: dict | None = None,
               telemetry_error: str | None = None) -> dict:
    """run.json: the loop's counts and ending, the receivers' counts, the emulator's exit
    code, and the code and machine that ran (everything the summary needs that is not in
    config.yaml, the traces or telemetry.json)."""
    fault = cycle.supervisor.fault
    return {
        "ending": ending_of(None if fault is None else fault.kind.value).value,
        "result": result,
        "fault": None if fault is None else {"kind": fault.kind.value, "detail": fault.detail,
                                             "cycle": cycle.fault_cycle},
        "firmware_watchdog": cycle.fw_watchdog,   # why a SAFE firmware was SAFE (else its overspeed trip)
        "loop": loop,
        "runs_completed": cycle.supervisor.runs_completed,
        "safe_commands_sent": cycle.safe_commands_sent,
        "stop_signal": signal_name(cycle.stop_signal) if cycle.stop_signal else None,
        "frames": {"wheel_encoders": cycle.replies.summary(), "rig_status": cycle.statuses.summary(),
                   "rig_timing": cycle.timing.summary(), "rig_thresholds": cycle.thresholds.summary(),
                   "firmware_reply_delay_max_us": cycle.firmware_reply_delay_max_us,
                   "firmware_windows_over_reply_budget": cycle.firmware_windows_over_reply_budget,
                   "late_frames": cycle.late_frames, "foreign_frames": cycle.foreign_frames,
                   "foreign_commands": cycle.foreign_commands,
                   "bad_frames": cycle.bad_frames},
        "emulator_exit_code": emulator_rc,
        "safe_stop": safe_stop,
        "internal_error": internal_error,
        "telemetry_error": telemetry_error,
        "ran_on": provenance(),
    }
