"""One campaign run on a worker: the effective config in, its summary out.

Pure in effect: the same kind and data give the same summary wherever they run (CPU
figures aside), so a run can be retried on another worker or run again alone.
"""

from __future__ import annotations

import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

from abs_hil.runtime.rerun_options import RERUN_OFF

from . import simulate
from .campaign_spec import build_experiment_configs, build_sil_config

TIMING_KEYS = ("cpu_s", "cpu_per_simulated_s", "cpu_share", "timing_us", "max_wake_lateness_ms", "external_stall",
               "emulator_reply_latency_us", "telemetry")


def run_one(kind: str, data: dict) -> dict:
    """The run's summary (as `abs-hil simulate` or `simulate --experiment` writes it)."""
    if kind == "sil":
        summary, _trace = simulate.run(build_sil_config(data))
        return summary
    from .experiment import run_experiment
    hil_cfg, emulator_cfg = build_experiment_configs(data)
    folder = Path(tempfile.mkdtemp(prefix="campaign-run-"))
    try:
        return run_experiment(hil_cfg, emulator_cfg, folder, rerun=RERUN_OFF).summary
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def run_on_worker(kind: str, data: dict) -> dict:
    """run_one's summary, and what running it cost on this worker: wall and CPU seconds
    (the logger child of an experiment included), the worker's pid and its resident
    memory after the run, for the campaign's figures (sil_harness/speed_bench.py)."""
    wall0, cpu0, children0 = time.monotonic(), time.process_time(), _children_cpu_s()
    summary = run_one(kind, data)
    return {"summary": summary, "worker": {
        "pid": os.getpid(), "wall_s": round(time.monotonic() - wall0, 4),
        "cpu_s": round(time.process_time() - cpu0 + _children_cpu_s() - children0, 4),
        "rss_mb": round(_rss_bytes() / 2**20, 2), "finished_unix_s": round(time.time(), 4)}}


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def comparable(summary: dict) -> dict:
    """The summary without what depends on the machine and the moment (CPU, timing)."""
    return {k: v for k, v in summary.items() if k not in TIMING_KEYS}
