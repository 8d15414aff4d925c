"""summary.json of a HIL run: result, quality against the emulator's truth, timing.

Computed from the run folder alone (`summarize`), which the run writes before it: what
only the loop knew at the end is its run.json (abs_hil/runtime/run_record.py), beside config.yaml, the
traces and the logger's telemetry.json. So `abs-hil summarize DIR` gives, byte for byte,
the summary.json the run wrote, and a fix to this module can be applied to old runs.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from abs_hil import plugins
from abs_hil.analysis.cpu import cpu_shares
from abs_hil.analysis.metrics import segment_metrics
from abs_hil.analysis.verdict import with_verdict
from abs_hil.config import HilConfig, load_run_config
from abs_hil.control.controller import departures_from_paper
from abs_hil.endings import ending_of
from abs_hil.records.run_folder import read_json, read_telemetry
from abs_hil.records.trace import read_csv
from abs_hil.safety.supervisor import REPLY_WINDOW_CYCLES, FaultKind
from firmware_protocol.codec import RIG_STATUS
from firmware_protocol.contract import (
    CYCLE_COUNTER_MODULO,
    FIRMWARE_REPLY_BUDGET_US,
    REPLY_DELAY_MAX_US,
    WATCHDOG_TIMEOUT_S,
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


def format_hil_summary(s: dict) -> str:
    """The summary as `abs-hil run` prints it at the end."""
    lines = [f"result: {s['result']}",
             f"controller {s['controller']}  clock {s['clock']}  cycles {s['cycles']}  "
             f"missed {s['missed_cycles']}  late {s['late_cycles']}  rejected frames {s['frames']['bad_frames']}"
             f" ({s['frames']['wheel_encoders']['STALE']} answers to earlier cycles)  read late "
             f"{s['frames']['late_frames']}"]
    for seg in s.get("segments", []):
        share = "-" if seg["pd_share"] is None else f"{seg['pd_share']:.3f}"
        lines.append(f"  {seg['road']:17s} slip_ref {seg['slip_ref']:.3f}  rms error {seg['slip_rms_error']:.4f}"
                     f" ({s.get('slip_measured_against', '')})  PD share {share}  chatter {seg['chatter_nm']:.2f} N m")
    if s.get("stop_distance_m") is not None:
        ideal = (f", {s['stop_distance_ratio']:.3f} x the ideal {s['ideal_stop_distance_m']:.2f} m"
                 if s.get("stop_distance_ratio") is not None else "")
        lines.append(f"stop: {s['stop_distance_m']:.2f} m in {s['stop_time_s']:.2f} s "
                     f"({s.get('stop_measured_by')}){ideal}")
    over = s["frames"].get("firmware_windows_over_reply_budget")
    if over:
        timing, worst = s["frames"]["rig_timing"], s["frames"]["firmware_reply_delay_max_us"]
        lines.append(f"firmware: a reply later than its {FIRMWARE_REPLY_BUDGET_US} us budget in {over} of "
                     f"{timing['OK'] + timing['OK_SOME_LOST']} RigTiming windows (worst "
                     f"{'at least ' if worst >= REPLY_DELAY_MAX_US else ''}{worst} us)")
    cpu = {proc: phases["run"] for proc, phases in s.get("cpu_share", {}).items() if "run" in phases}
    if cpu:
        lines.append("cpu, share of one core over the run: " + "  ".join(f"{p} {v:.3f}" for p, v in cpu.items())
                     + "  (summary.json cpu_share: per phase)")
    verdict = s.get("verdict")
    if verdict is not None:
        lines.append(f"expectations: {'all met' if verdict['pass'] else 'FAILED'} "
                     f"({sum(c['pass'] for c in verdict['checks'])} of {len(verdict['checks'])} held)")
    timing = s.get("timing_us")
    if timing:
        for name, p in timing.items():
            if p and p["n"]:
                lines.append(f"  {name:14s} p50 {p['p50']:8.1f}  p99 {p['p99']:8.1f}  p99.9 {p['p99.9']:8.1f}"
                             f"  max {p['max']:8.1f} us")
    return "\n".join(lines)


def summary_text(summary: dict) -> str:
    """summary.json's bytes."""
    return json.dumps(summary, indent=2) + "\n"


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


# A wake-up this late is not the loop's own doing: the machine (a VM stall) or another
# process held it off its CPU. Which one the loop cannot tell: the emulator's Rerun threads,
# at FIFO priority, once did it (the test suite's FIFO-99 witnesses tell them apart).
EXTERNAL_STALL_US = 20_000.0


def stall_evidence(lateness_us: np.ndarray, k: np.ndarray | None = None, period_s: float = 0.001,
                   t0_unix_s: float | None = None) -> dict:
    """The loop's worst wake lateness, and whether it proves an external stall: a run whose
    link fault follows such a stall was stopped by something outside the loop, and says
    so. A wake-up that skipped cycles (the clock counts them missed and measures from the
    next deadline) was late by those cycles too: a loop held off its CPU for 100 ms once
    showed 0.02 ms. With the wall time of cycle 0's deadline, also when that wake-up came,
    to be matched with what else on the machine saw a stall then."""
    measured = np.asarray(lateness_us, dtype=float)
    late = measured
    if k is not None and len(k) > 1:
        late = measured.copy()
        late[1:] += np.maximum(np.diff(np.asarray(k, dtype=float)) - 1.0, 0.0) * period_s * 1e6
    if not len(late):
        return {"max_wake_lateness_ms": 0.0, "external_stall": False}
    i = int(late.argmax())
    worst = float(late[i])
    evidence = {"max_wake_lateness_ms": round(worst / 1000, 2), "external_stall": worst > EXTERNAL_STALL_US}
    if t0_unix_s is not None and k is not None:
        evidence["max_wake_lateness_at_unix_s"] = round(t0_unix_s + float(k[i]) * period_s + measured[i] / 1e6, 3)
    return evidence


# A stall lies "before the fault" when it ends at most this long after its give-up window
# began: a fault is seen a cycle, or a RigStatus period (the firmware's SAFE), after its cause.
STALL_WINDOW_SLACK_S = 2 * RIG_STATUS.cycle_time_s


def give_up_s(cfg: HilConfig, kind: FaultKind, firmware_watchdog: bool) -> float | None:
    """How long a stall must last to cause a fault of this kind: the cycles or the time after
    which it is declared. None where no stall of the machine can: the loop's own overruns,
    a firmware SAFE that its watchdog did not cause (the overspeed trip), every other kind."""
    safety, period = cfg.safety, cfg.period_s
    if kind is FaultKind.REPLIES_LOST:
        return (safety.max_missed_replies + 1) * period
    if kind is FaultKind.REPLY_SHARE:
        return (REPLY_WINDOW_CYCLES - round(safety.min_reply_share * REPLY_WINDOW_CYCLES)) * period
    if kind is FaultKind.STATUS_LOST:
        return safety.status_timeout_s
    if kind is FaultKind.FIRMWARE_SAFE and firmware_watchdog:
        return WATCHDOG_TIMEOUT_S
    return None


def machine_stall(cfg: HilConfig, fault: dict | None, firmware_watchdog: bool, trace: dict | None,
                  t0_unix_s: float | None) -> dict | None:
    """For a run that ended in a fault (run.json's: kind, detail, cycle): whether a stall of
    the machine could have caused it, the window it must overlap (its give-up before the
    fault, on the wall clock, to be matched with what else saw a stall), and the loop's own
    longest hold-up overlapping it. None: no fault."""
    if fault is None:
        return None
    give_up = give_up_s(cfg, FaultKind(fault["kind"]), firmware_watchdog)
    if give_up is None or fault["cycle"] is None:
        return {"fault": fault["kind"], "a_stall_can_cause_it": False}
    period = cfg.period_s
    fault_s = fault["cycle"] * period
    start_s = fault_s - give_up - STALL_WINDOW_SLACK_S
    held_ms = 0.0
    if trace is not None and len(trace.get("k", [])):
        k = np.asarray(trace["k"], dtype=float)
        late_s = np.asarray(trace["lateness_us"], dtype=float) * 1e-6
        late_s[1:] += np.maximum(np.diff(k) - 1.0, 0.0) * period   # a wake-up that skipped cycles was late by them
        woke_s = k * period + np.asarray(trace["lateness_us"], dtype=float) * 1e-6
        overlapping = (woke_s >= start_s) & (woke_s - late_s <= fault_s + period)
        held_ms = round(float(late_s[overlapping].max()) * 1000, 2) if overlapping.any() else 0.0
    window = None if t0_unix_s is None else [round(t0_unix_s + start_s, 3), round(t0_unix_s + fault_s + period, 3)]
    return {"fault": fault["kind"], "a_stall_can_cause_it": True, "give_up_ms": round(give_up * 1000, 1),
            "window_unix_s": window, "loop_held_up_ms": held_ms, "loop_held_up_long_enough": held_ms >= give_up * 1000}


def lateness_as_cyclictest_counts_it(lateness_us: np.ndarray, k: np.ndarray, period_s: float) -> np.ndarray:
    """The loop's wake lateness with every skipped deadline counted as cyclictest counts it.

    After an overrun the loop skips the deadlines it missed and measures its lateness from
    the next one; cyclictest, held up as long, wakes once for each missed deadline, late by
    its distance from each. So a wake x late after s skipped deadlines is s + 1 samples:
    x + s periods, x + (s - 1) periods, ..., x.
    """
    measured = np.asarray(lateness_us, dtype=float)
    skipped = np.zeros(len(measured), dtype=np.int64)
    if len(measured) > 1:
        skipped[1:] = np.maximum(np.diff(np.asarray(k, dtype=np.int64)) - 1, 0)
    if not skipped.any():
        return measured
    period_us = period_s * 1e6
    extra = [measured[i] + period_us * np.arange(1, s + 1) for i, s in enumerate(skipped) if s]
    return np.concatenate([measured, *extra])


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
