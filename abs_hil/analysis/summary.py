"""summary.json of a HIL run: result, quality against the emulator's truth, timing.

Computed from the run folder alone (`summarize`), which the run writes before it: what
only the loop knew at the end is its run.json (abs_hil/runtime/run_record.py), beside config.yaml, the
traces and the logger's telemetry.json. So `abs-hil summarize DIR` gives, byte for byte,
the summary.json the run wrote, and a fix to this module can be applied to old runs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from abs_hil import plugins
from abs_hil.analysis.cpu import cpu_shares
from abs_hil.analysis.metrics import segment_metrics
from abs_hil.analysis.stalls import machine_stall, stall_evidence
from abs_hil.analysis.verdict import with_verdict
from abs_hil.config import HilConfig, load_run_config
from abs_hil.control.controller import departures_from_paper
from abs_hil.endings import ending_of
from abs_hil.records.run_folder import read_json, read_telemetry
from abs_hil.records.trace import read_csv
from firmware_protocol.contract import (
    CYCLE_COUNTER_MODULO,
)
from firmware_protocol.frames import FirmwareState
from firmware_protocol.run_files import EMULATOR_JSON, RUN_RECORD, TRACE_CSV, TRUTH_CSV
from firmware_protocol.truth import TRUTH_COLUMN as T


def percentiles_us(values: np.ndarray) -> dict:
    if len(values) == 0:
        return {"p50": None, "p99": None, "p99.9": None, "max": None, "n": 0}
    q = np.percentile(values, [50, 99, 99.9])
    return {"p50": round(float(q[0]), 1), "p99": round(float(q[1]), 1), "p99.9": round(float(q[2]), 1),
            "max": round(float(values.max()), 1), "n": int(len(values))}


def summarize(run_dir: Path) -> dict:
    """summary.json's content, from the run folder alone."""
    cfg = load_run_config(run_dir)
    record = read_json(run_dir / RUN_RECORD)
    try:
        return with_verdict(_with_safe_stop(_summary(cfg, run_dir, record), record), cfg.expect)
    except Exception as exc:  # a run always has its summary: the loop's own account
        return with_verdict(fallback_summary(cfg, run_dir, record, exc), cfg.expect)


def fallback_summary(cfg: HilConfig, run_dir: Path, record: dict, error: Exception) -> dict:
    """The summary of a run whose files could not be read back (a corrupt trace, say)."""
    try:
        telemetry = _telemetry(run_dir, record)
    except (OSError, ValueError) as exc:
        telemetry = {"error": f"the logger's statistics cannot be read: {exc}"}
    summary = {**_loop_summary(cfg, record, telemetry),
               "summary_error": f"the run's files could not be summarised: {type(error).__name__}: {error}"}
    return _with_safe_stop(summary, record)


def _with_safe_stop(summary: dict, record: dict) -> dict:
    if record["safe_stop"] is not None:
        summary["safe_stop"] = record["safe_stop"]
        summary["internal_error"] = record["internal_error"]
    return summary


def _telemetry(run_dir: Path, record: dict) -> dict:
    """The logger's statistics as the loop got them (Telemetry.close)."""
    if record.get("telemetry_error"):
        return {"error": record["telemetry_error"]}
    return read_telemetry(run_dir)


def _loop_summary(cfg: HilConfig, record: dict, telemetry: dict) -> dict:
    """What summary.json says from the loop's own account, with no trace read."""
    loop = record["loop"]
    return {
        # a run.json from before runs had an ending: from its fault, as abs_hil/endings.py draws the line
        "ending": record.get("ending") or ending_of((record["fault"] or {}).get("kind")).value,
        "result": record["result"],
        "fault": record["fault"],
        "controller": cfg.controller.mode,
        "learning_law": cfg.controller.nffc.learning.law,
        "controller_departures_from_paper": departures_from_paper(cfg.controller),
        "clock": cfg.emulator.clock,
        "bus": cfg.bus.describe(),
        "cycles": loop["cycles"],
        "duration_s": round(loop["cycles"] * cfg.period_s, 3),
        "missed_cycles": loop["missed_cycles"],
        "late_cycles": loop["late_cycles"],
        "runs_completed": record["runs_completed"],
        "safe_commands_sent": record["safe_commands_sent"],
        "stop_signal": record["stop_signal"],
        "frames": {**record["frames"], "queued_before_start": loop["queued_before_start"]},
        "telemetry": telemetry,
        "emulator_exit_code": record["emulator_exit_code"],
    }


def _summary(cfg: HilConfig, run_dir: Path, record: dict) -> dict:
    telemetry = _telemetry(run_dir, record)
    loop = record["loop"]
    summary = _loop_summary(cfg, record, telemetry)
    trace_path = run_dir / TRACE_CSV
    if not trace_path.exists():
        # The logger died or was killed: the loop's own account above is all there is.
        summary["trace_missing"] = ("trace.csv was not written (the telemetry logger did not finish it: "
                                    f"{telemetry.get('error', 'see telemetry')}); figures from the loop's counts only")
        return summary
    trace = read_csv(trace_path)
    truth_path = run_dir / TRUTH_CSV
    truth = read_csv(truth_path) if truth_path.exists() else None
    if truth is None:
        summary["truth"] = ("none: no truth.csv (a real rig's run has none); slip and stop are the controller's "
                            "own estimate")
    summary["cpu_share"] = _cpu(trace, truth, telemetry)
    if truth is not None and T.reply_latency_us in truth:
        summary["emulator_reply_latency_us"] = _by_state(truth, T.reply_latency_us)
    if len(trace.get("k", [])) == 0:
        return summary
    replied = trace["reply"] == 1
    summary["timing_us"] = {
        "wake_lateness": percentiles_us(trace["lateness_us"]) if cfg.emulator.clock == "realtime" else None,
        "round_trip": percentiles_us(trace["rtt_us"][replied]),
        "compute": percentiles_us(trace["compute_us"]),
    }
    if cfg.emulator.clock == "realtime":
        summary.update(stall_evidence(trace["lateness_us"], trace["k"], cfg.period_s, loop["t0_unix_s"]))
        summary["machine_stall"] = machine_stall(cfg, record["fault"], record["firmware_watchdog"], trace,
                                                 loop["t0_unix_s"])
    abs_rows = trace["phase"] == "ABS"
    if abs_rows.any():
        t = trace["t_s"]
        brake_t0 = float(t[abs_rows][0])
        label = np.where(trace["slip_ref"] == cfg.experiment.slip_ref, "slip_ref", "slip_ref_stepped")
        truth_slip = truth_at_cycles(truth, trace["k"]) if truth is not None else None
        slip = truth_slip if truth_slip is not None else trace["slip_est"]
        sel = abs_rows
        summary["slip_measured_against"] = "emulator truth" if truth_slip is not None else "controller estimate"
        summary["segments"] = segment_metrics(t[sel] - brake_t0, label[sel], slip[sel], trace["slip_ref"][sel],
                                              trace["tau_c"][sel], trace["tau"][sel], trace["tau_brake"][sel],
                                              float("inf"))
        if truth_slip is not None:
            err = trace["slip_est"][sel] - truth_slip[sel]
            summary["estimator_slip_rms_error"] = float(np.sqrt(np.mean(err * err)))
    summary.update(_stop(cfg, trace, truth))
    summary.update(_ideal(cfg, run_dir, trace, truth, summary["stop_distance_m"]))
    return summary


def _ideal(cfg: HilConfig, run_dir: Path, trace: dict, truth: dict | None, stop_distance_m: float | None) -> dict:
    """The lag-aware ideal stop from the same speed on the plant model, and the run's
    stop distance over it (the SIL harness computes it: abs_hil has no plant model)."""
    ideal_stop = plugins.find("ideal")
    braking = (np.flatnonzero(truth[T.state] == FirmwareState.BRAKING.name) if truth is not None
               else np.empty(0, dtype=int))
    if truth is not None and len(braking):
        initial_speed = float(truth[T.road_speed_mps][braking[0]])
    else:
        abs_rows = np.flatnonzero(trace["phase"] == "ABS")
        if not len(abs_rows):
            return {}
        initial_speed = float(trace["road_speed_mps"][abs_rows[0]])
    if ideal_stop is None:
        return {"ideal_stop_distance_m": None, "ideal_model": "none (the SIL harness is not installed)"}
    emulator_json = run_dir / EMULATOR_JSON
    plant = read_json(emulator_json).get("plant") if emulator_json.exists() else None
    ideal = ideal_stop(cfg, plant, initial_speed)
    ratio = stop_distance_m / ideal["ideal_stop_distance_m"] if stop_distance_m is not None else None
    return {**ideal, "stop_distance_ratio": round(ratio, 4) if ratio is not None else None}


def _cpu(trace: dict, truth: dict | None, telemetry: dict) -> dict:
    """User+system CPU seconds per wall second of each process, per phase (abs_hil.analysis.cpu).
    The emulator's phases are its firmware states (BRAKING is the controller's ABS)."""
    shares = {"loop": cpu_shares(trace["t_s"], trace["phase"], trace["cpu_s"]) if "cpu_s" in trace else {}}
    if truth is not None and T.cpu_s in truth and not np.isnan(truth[T.cpu_s]).all():
        shares["emulator"] = cpu_shares(truth[T.t_s], truth[T.state], truth[T.cpu_s])
    if "cpu_share" in telemetry:
        shares["logger"] = telemetry["cpu_share"]
    return shares


def _by_state(truth: dict, column: str) -> dict:
    """Percentiles of a truth column per firmware state, over the rows that have a value."""
    values, states = truth[column], truth[T.state]
    has = ~np.isnan(values)
    return {str(state): percentiles_us(values[has & (states == state)]) for state in dict.fromkeys(states[has])}


def truth_at_cycles(truth: dict, ks: np.ndarray) -> np.ndarray | None:
    """The emulator's true slip at each controller cycle's sample time t_k.

    Truth rows are the firmware's 1 ms ticks, each tagged with the last cycle counter it
    had accepted; the last tick tagged k - 1 is the state at t_k, when command k arrived.
    """
    cyc = truth[T.cycle].astype(np.int64)
    valid = cyc >= 0
    if not valid.any():
        return None
    c = cyc[valid]
    k0 = int(ks[0]) + (int(c[0]) - int(ks[0])) % CYCLE_COUNTER_MODULO
    absolute = k0 + np.concatenate([[0], np.cumsum(np.diff(c) % CYCLE_COUNTER_MODULO)])
    slips = truth[T.slip][valid]
    idx = np.searchsorted(absolute, ks - 1, side="right") - 1
    return np.where(idx >= 0, slips[np.clip(idx, 0, len(slips) - 1)], np.nan)


def _stop(cfg: HilConfig, trace: dict, truth: dict | None) -> dict:
    """Stop distance and time from brake start (the rig's road-wheel distance when known)."""
    phases = trace["phase"]
    braking = np.isin(phases, ("ABS", "FULL_BRAKE", "STOPPED"))
    if not braking.any():
        return {"stop_distance_m": None, "stop_time_s": None}
    t = trace["t_s"]
    t0 = float(t[braking][0])
    stopped = phases == "STOPPED"
    t1 = float(t[stopped][0]) if stopped.any() else None
    if truth is not None and t1 is not None:
        states = truth[T.state]
        start = np.flatnonzero(states == FirmwareState.BRAKING.name)
        end = np.flatnonzero(states == FirmwareState.STOPPED.name)
        if len(start) and len(end):
            d = truth[T.road_distance_m]
            return {"stop_distance_m": round(float(d[end[0]] - d[start[0]]), 3),
                    "stop_time_s": round(float(truth[T.t_s][end[0]] - truth[T.t_s][start[0]]), 3),
                    "stop_measured_by": "emulator truth (BRAKING to STOPPED)"}
    speed = trace["road_speed_mps"][braking]
    dist = float(np.sum(np.clip(speed, 0, None)) * cfg.period_s)
    return {"stop_distance_m": round(dist, 3) if t1 else None, "stop_time_s": round(t1 - t0, 3) if t1 else None,
            "stop_measured_by": "controller estimate"}
