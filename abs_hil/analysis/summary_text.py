"""summary.json as people read it: the lines `abs-hil run` prints, and the file's own text."""

from __future__ import annotations

import json

from firmware_protocol.contract import FIRMWARE_REPLY_BUDGET_US, REPLY_DELAY_MAX_US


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
