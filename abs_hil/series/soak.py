"""`abs-hil soak`: the experiment back to back for a while, watching every process's resources.

Each run is a whole `abs-hil run` in its own folder (rig-sim child, logger child, loop).
A sampler process (abs_hil/series/sampler.py, at nice 10) records once a second, for this process and each of its
children, resident memory and open file descriptors, and the shared-memory segments in
/dev/shm: samples.csv. The report says how they grew, what telemetry lost and how every
run ended.
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from abs_hil.exitcodes import EXIT_INTERRUPTED
from abs_hil.logs import quiet
from abs_hil.runtime import hil
from abs_hil.runtime.rerun_options import RerunOptions
from abs_hil.safety.arming import Clearance
from abs_hil.series.sampler import SAMPLE_EVERY_S


def run_soak(minutes: float, out: Path, clearance: Clearance, rerun: RerunOptions) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    samples = out / "samples.csv"
    marker = out / "current_run"
    sampler = subprocess.Popen([sys.executable, "-m", "abs_hil.series.sampler", str(os.getpid()), str(samples)])
    results, interrupted = [], False
    end = time.monotonic() + 60.0 * minutes
    try:
        n = 0
        while time.monotonic() < end:
            n += 1
            marker.write_text(f"{n}\n")
            run_dir = out / f"run-{n:03d}"
            with quiet(hil.LOG):
                outcome = hil.run(clearance, run_dir, rerun=rerun)
            code, summary = outcome.code, outcome.summary
            results.append(summary)
            print(f"run {n}: {summary['result'][:70]}  missed {summary['missed_cycles']} of {summary['cycles']}",
                  flush=True)
            if code == EXIT_INTERRUPTED:
                interrupted = True
                break
        marker.write_text("end\n")
        time.sleep(2.5 * SAMPLE_EVERY_S)  # samples after the last run: every child gone
    except KeyboardInterrupt:  # between two runs (during one, the run ends in order itself)
        interrupted = True
    finally:
        sampler.terminate()
        sampler.wait(5)
    return {**report(results, _read_samples(samples)), "minutes": minutes, "interrupted": interrupted}


def _read_samples(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return [{**r, "rss_mb": float(r["rss_mb"]), "fds": int(r["fds"]), "shm_segments": int(r["shm_segments"]),
                 "t_s": float(r["t_s"])} for r in csv.DictReader(fh)]


def rss_trend_pct(per_run_mb: list[float]) -> float:
    """Growth over the runs after the first, from a least-squares line through each run's
    median RSS: a leak climbs run after run, while the allocator's ups and downs of a few
    MB (a Python heap is not returned to the system at once) average out."""
    if len(per_run_mb) < 2:
        return 0.0
    x = np.arange(len(per_run_mb), dtype=float)
    slope, start = np.polyfit(x, np.asarray(per_run_mb), 1)
    return float(100 * slope * x[-1] / start)


def report(results: list[dict], samples: list[dict]) -> dict:
    """The loop's process: RSS and open files from the end of its first run to the end of
    the soak, and the RSS trend over the runs after the first; for the per-run children,
    the largest value of the first run and of the last."""
    loop = [s for s in samples if s["role"] == "loop"]
    first_run_over = [s for s in loop if s["run"] not in ("", "1")]
    after_first = first_run_over[0] if first_run_over else (loop[0] if loop else None)
    last = loop[-1] if loop else None
    later_runs = sorted({s["run"] for s in first_run_over if s["run"] != "end"}, key=int)
    medians = [float(np.median([s["rss_mb"] for s in first_run_over if s["run"] == r])) for r in later_runs]
    roles: dict = {}
    if after_first and last:
        roles["loop"] = {"rss_mb_after_first_run": after_first["rss_mb"], "rss_mb_at_end": last["rss_mb"],
                         "rss_growth_pct": round(100 * (last["rss_mb"] / after_first["rss_mb"] - 1), 2),
                         "rss_trend_pct": round(rss_trend_pct(medians), 2),
                         "fds_after_first_run": after_first["fds"], "fds_at_end": last["fds"]}
    runs = sorted({s["run"] for s in samples if s["run"] not in ("", "end")}, key=int)
    for role in ("emulator", "logger"):
        per_run = {r: [s for s in samples if s["role"] == role and s["run"] == r] for r in runs}
        per_run = {r: v for r, v in per_run.items() if v}
        if per_run:
            first, lastr = per_run[min(per_run, key=int)], per_run[max(per_run, key=int)]
            roles[role] = {"rss_mb_first_run": max(s["rss_mb"] for s in first),
                           "rss_mb_last_run": max(s["rss_mb"] for s in lastr),
                           "fds_first_run": max(s["fds"] for s in first), "fds_last_run": max(s["fds"] for s in lastr)}
    shm = [s["shm_segments"] for s in samples]
    end_shm = [s["shm_segments"] for s in samples if s["run"] == "end"]
    telemetry = [r.get("telemetry", {}) for r in results]
    return {
        "runs": len(results), "stopped": sum(r["result"] == "STOPPED" for r in results),
        "results": [r["result"] for r in results],
        "samples": len(samples), "processes": roles,
        "shm_segments_max": max(shm) if shm else None, "shm_segments_at_end": end_shm[-1] if end_shm else None,
        "trace_rows_lost": sum(t.get("trace_rows_lost", 0) for t in telemetry),
        "frames_lost": sum(t.get("frames_lost", 0) for t in telemetry),
    }


def format_report(r: dict) -> str:
    lines = [f"soak of {r['minutes']:g} min: STOPPED {r['stopped']} of {r['runs']} runs; "
             f"telemetry lost {r['trace_rows_lost']} trace rows and {r['frames_lost']} frames; "
             f"{r['samples']} samples"]
    for n, res in enumerate(r["results"], 1):
        if res != "STOPPED":
            lines.append(f"  not stopped: run {n}: {res}")
    p = r["processes"]
    if "loop" in p:
        lp = p["loop"]
        lines.append(f"  loop process: RSS {lp['rss_mb_after_first_run']:.1f} MB after the first run, "
                     f"{lp['rss_mb_at_end']:.1f} MB at the end ({lp['rss_growth_pct']:+.2f} %; trend over the "
                     f"later runs {lp['rss_trend_pct']:+.2f} %); open files {lp['fds_after_first_run']} -> "
                     f"{lp['fds_at_end']}")
    for role in ("emulator", "logger"):
        if role in p:
            q = p[role]
            lines.append(f"  {role} (one per run): RSS {q['rss_mb_first_run']:.1f} MB in the first run, "
                         f"{q['rss_mb_last_run']:.1f} MB in the last; open files {q['fds_first_run']} -> "
                         f"{q['fds_last_run']}")
    lines.append(f"  shared-memory segments: at most {r['shm_segments_max']}, {r['shm_segments_at_end']} after "
                 "the last run")
    return "\n".join(lines)
