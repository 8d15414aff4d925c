"""`abs-hil bench`: the default experiment N times in a row, against the machine's own floor.

Each run is a whole `abs-hil run` (rig-sim child, logger, realtime loop) in its own folder.
The bench then reports how many reached STOPPED, the loop's missed cycles and wake
lateness next to what `cyclictest` (Debian rt-tests) measures on the same machine with
the same policy in the same bench, each process's CPU per phase (summary.json's
`cpu_share`, the worst run), and the emulator's reply latency per firmware state.
Optionally a CPU hog keeps one core busy for the whole bench, cyclictest included.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from abs_hil.analysis.stalls import skipped_before
from abs_hil.analysis.summary import percentiles_us
from abs_hil.config import HilConfig
from abs_hil.exitcodes import EXIT_INTERRUPTED
from abs_hil.logs import quiet
from abs_hil.provenance import code_commit, machine_line
from abs_hil.records.trace import read_csv
from abs_hil.runtime import hil
from abs_hil.runtime.rerun_options import RerunOptions
from abs_hil.safety.arming import Clearance
from firmware_protocol.contract import PERIOD_S
from firmware_protocol.run_files import TRACE_CSV

FLOOR_LATE_US = 1000.0   # a wake-up more than one period late: a missed cycle for the loop



def lateness_as_cyclictest_counts_it(lateness_us: np.ndarray, k: np.ndarray, period_s: float) -> np.ndarray:
    """The loop's wake lateness with every skipped deadline counted as cyclictest counts it.

    After an overrun the loop skips the deadlines it missed and measures its lateness from
    the next one; cyclictest, held up as long, wakes once for each missed deadline, late by
    its distance from each. So a wake x late after s skipped deadlines is s + 1 samples:
    x + s periods, x + (s - 1) periods, ..., x.
    """
    measured = np.asarray(lateness_us, dtype=float)
    skipped = skipped_before(k)
    if not skipped.any():
        return measured
    period_us = period_s * 1e6
    extra = [measured[i] + period_us * np.arange(1, s + 1) for i, s in enumerate(skipped) if s]
    return np.concatenate([measured, *extra])


def bench_config(base: HilConfig, fifo: int, cpu: int | None, emulator_cpu: int | None,
                 emulator_fifo: int) -> HilConfig:
    return replace(
        base, status_line=False,
        realtime=replace(base.realtime, sched_fifo_priority=fifo, cpu=cpu, mlockall=fifo > 0),
        emulator=replace(base.emulator, fifo_priority=emulator_fifo, cpu=emulator_cpu))


class CpuHog:
    """A process that keeps one core busy at normal priority, as a browser tab or a build would."""

    def __enter__(self) -> CpuHog:
        self.proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        return self

    def __exit__(self, *exc: object) -> None:
        self.proc.kill()
        self.proc.wait()


def cyclictest_floor(cycles: int, fifo: int) -> dict:
    """cyclictest, one thread at 1 ms: lateness percentiles and wake-ups over one period late.
    {'error': why} when it cannot run."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return {"error": "cyclictest not installed (Debian rt-tests; make test installs it as root)"}
    policy = ["--policy=fifo", f"--priority={fifo}"] if fifo else ["--policy=other"]
    cmd = [exe, "--threads=1", "--interval=1000", f"--loops={cycles}", "--quiet", "--mlockall",
           "--histogram=30000", *policy]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=cycles / 1000 * 3 + 30)
    except subprocess.TimeoutExpired:
        return {"error": "cyclictest did not finish"}
    if out.returncode != 0:
        return {"error": f"cyclictest failed: {(out.stderr or out.stdout).strip()[-200:]}"}
    return parse_histogram(out.stdout)


def parse_histogram(text: str) -> dict:
    """cyclictest --histogram output: one 'latency_us count' line per bucket, then overflows."""
    counts = np.zeros(30000, dtype=np.int64)
    overflows, worst = 0, None
    for line in text.splitlines():
        if m := re.match(r"^(\d+)\s+(\d+)\s*$", line):
            counts[int(m.group(1))] = int(m.group(2))
        elif m := re.match(r"^# Histogram Overflows:\s+(\d+)", line):
            overflows = int(m.group(1))
        elif m := re.match(r"^# Max Latencies:\s+(\d+)", line):
            worst = int(m.group(1))
    n = int(counts.sum()) + overflows
    if n == 0:
        return {"error": "cyclictest printed no histogram"}
    cum = np.cumsum(counts)

    def q(f: float) -> float:
        i = int(np.searchsorted(cum, f * n))
        return float(i) if i < len(counts) else float("inf")

    late = int(counts[int(FLOOR_LATE_US) + 1:].sum()) + overflows
    return {"n": n, "p50": q(0.5), "p99": q(0.99), "p99.9": q(0.999),
            "max": float(worst) if worst is not None else q(1.0), "late_over_1ms": late}


def host_steal_s() -> float:
    """CPU time the hypervisor took from this VM, all CPUs (/proc/stat 'steal'; 0 on bare metal)."""
    try:
        fields = open("/proc/stat").readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def run_bench(runs: int, out: Path, clearance: Clearance, hog: bool, floor_cycles: int,
              rerun: RerunOptions) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    fifo = clearance.config.realtime.sched_fifo_priority
    results, interrupted = [], False
    with CpuHog() if hog else contextlib.nullcontext():
        for i in range(runs):
            run_dir = out / f"run-{i + 1:02d}"
            steal0 = host_steal_s()
            with quiet(hil.LOG):  # the bench prints one line per run instead
                outcome = hil.run(clearance, run_dir, rerun=rerun)
            code, summary = outcome.code, dict(outcome.summary)
            summary["host_steal_ms"] = round(1000 * (host_steal_s() - steal0), 1)
            results.append((code, summary, run_dir))
            print(f"run {i + 1}/{runs}: {summary['result'][:70]}  missed {summary['missed_cycles']} of "
                f"{summary['cycles']}", flush=True)
            if code == EXIT_INTERRUPTED:  # Ctrl-C ends the bench, not only this run
                interrupted = True
                break
        if interrupted or not floor_cycles:
            floor = {"error": "not measured (" + ("interrupted" if interrupted else "--floor-cycles 0") + ")"}
        else:
            floor = cyclictest_floor(floor_cycles, fifo)
    return {**report(results, floor, fifo, hog), "interrupted": interrupted}


def report(results: list, floor: dict, fifo: int, hog: bool) -> dict:
    summaries = [s for _, s, _ in results]
    cycles = sum(s["cycles"] for s in summaries)
    missed = sum(s["missed_cycles"] for s in summaries)
    lateness = np.concatenate([_lateness(d, s) for _, s, d in results]) if results else np.empty(0)
    cpu: dict = {}
    for s in summaries:
        for proc, phases in s.get("cpu_share", {}).items():
            worst = cpu.setdefault(proc, {})
            for phase, share in phases.items():
                worst[phase] = max(share, worst.get(phase, 0.0))
    reply: dict = {}
    for s in summaries:
        for state, p in s.get("emulator_reply_latency_us", {}).items():
            if p["n"]:
                reply[state] = max(p["p99"], reply.get(state, 0.0))
    return {
        **stamp(),
        "policy": f"SCHED_FIFO {fifo}" if fifo else "SCHED_OTHER", "cpu_hog": hog,
        "runs": len(results), "stopped": sum(s["result"] == "STOPPED" for s in summaries),
        "external_stalls": sum(bool(s.get("external_stall")) for s in summaries),
        "results": [s["result"] for s in summaries],
        "host_steal_ms": [s.get("host_steal_ms", 0.0) for s in summaries],
        "cycles": cycles, "missed_cycles": missed,
        "missed_per_1000": round(1000 * missed / cycles, 2) if cycles else None,
        "wake_lateness_us": percentiles_us(lateness),
        "floor": floor,
        "floor_late_per_1000": round(1000 * floor["late_over_1ms"] / floor["n"], 2) if "n" in floor else None,
        "cpu_share_worst_run": cpu,
        "control_worst_run": control_worst(summaries),
        "emulator_reply_latency_p99_us_worst_run": reply,
    }


def _lateness(run_dir: Path, summary: dict) -> np.ndarray:
    """A run's wake lateness with every skipped deadline a sample, as cyclictest counts its own."""
    trace = read_csv(run_dir / TRACE_CSV)
    if "lateness_us" not in trace:
        return np.empty(0)
    return lateness_as_cyclictest_counts_it(trace["lateness_us"], trace["k"], PERIOD_S)


def control_worst(summaries: list[dict]) -> dict:
    """Per reference phase the worst slip RMS error, PD share and chatter over the runs
    that stopped, and the worst stop distance over the ideal stop."""
    worst: dict = {}
    stopped = [s for s in summaries if s["result"] == "STOPPED"]
    for s in stopped:
        for seg in s.get("segments", []):
            w = worst.setdefault(seg["road"], {})
            for key in ("slip_rms_error", "pd_share", "chatter_nm"):
                if seg.get(key) is not None:
                    w[key] = max(w.get(key, 0.0), seg[key])
    ratios = [s["stop_distance_ratio"] for s in stopped if s.get("stop_distance_ratio") is not None]
    return {"segments": worst, "stop_distance_ratio": max(ratios) if ratios else None}


def stamp() -> dict:
    """Where and when a benchmark's figures come from: machine, date, commit."""
    return {"machine": machine_line(), "date": time.strftime("%Y-%m-%d %H:%M"), "commit": code_commit() or "unknown"}


def format_report(r: dict) -> str:
    lat, floor = r["wake_lateness_us"], r["floor"]
    lines = [f"machine: {r['machine']}; {r['date']}, commit {r['commit']}",
             f"policy {r['policy']}{', one core kept busy by a CPU hog' if r['cpu_hog'] else ''}",
             f"STOPPED: {r['stopped']} of {r['runs']} runs"
             + (f" ({r['external_stalls']} with an external stall over 20 ms)" if r["external_stalls"] else "")]
    for n, res in enumerate(r["results"], 1):
        if res != "STOPPED":
            lines.append(f"  not stopped: run {n}: {res} (host steal during it {r['host_steal_ms'][n - 1]:g} ms)")
    steal = sorted(r["host_steal_ms"])
    if steal:
        lines.append(f"host steal per run (CPU time the hypervisor took, both cores): "
                     f"median {steal[len(steal) // 2]:g} ms, max {steal[-1]:g} ms")
    if "n" in floor:
        # A floor that saw no late wake-up gives no ratio (it was not infinitely better).
        ratio = (f"ratio {r['missed_per_1000'] / r['floor_late_per_1000']:.2f}" if r["floor_late_per_1000"]
                 else "no ratio: the floor saw none")
        lines += [f"missed cycles: {r['missed_cycles']} of {r['cycles']} = {r['missed_per_1000']:.2f} per 1000; "
                  f"cyclictest floor {floor['late_over_1ms']} of {floor['n']} wake-ups over 1 ms late = "
                  f"{r['floor_late_per_1000']:.2f} per 1000; {ratio}",
                  "wake lateness [us]   p50      p99    p99.9      max   (each missed deadline a wake-up, as "
                  "cyclictest counts)",
                  f"  loop          {lat['p50']:8.1f} {lat['p99']:8.1f} {lat['p99.9']:8.1f} {lat['max']:8.1f}",
                  f"  cyclictest    {floor['p50']:8.1f} {floor['p99']:8.1f} {floor['p99.9']:8.1f} {floor['max']:8.1f}"]
    else:
        lines += [f"missed cycles: {r['missed_cycles']} of {r['cycles']} = {r['missed_per_1000']:.2f} per 1000; "
                  f"floor: {floor['error']}",
                  f"wake lateness [us]: p50 {lat['p50']} p99 {lat['p99']} p99.9 {lat['p99.9']} max {lat['max']}"]
    lines.append("CPU, share of one core (worst run):")
    for proc, phases in r["cpu_share_worst_run"].items():
        lines.append(f"  {proc:9s} " + "  ".join(f"{ph} {v:.3f}" for ph, v in phases.items()))
    control = r["control_worst_run"]
    for phase, w in control["segments"].items():
        lines.append(f"control, worst stopped run, {phase}: slip RMS {w['slip_rms_error']:.4f}, PD share "
                     f"{w.get('pd_share', float('nan')):.3f}, chatter {w['chatter_nm']:.2f} N m")
    if control["stop_distance_ratio"] is not None:
        lines.append(f"stop distance over the ideal stop, worst stopped run: {control['stop_distance_ratio']:.4f}")
    reply = r["emulator_reply_latency_p99_us_worst_run"]
    lines.append("emulator reply latency p99 [us] by firmware state (worst run): "
                 + "  ".join(f"{st} {v:.0f}" for st, v in reply.items()))
    return "\n".join(lines)
