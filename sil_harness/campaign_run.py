"""One campaign run on a worker: the effective config in, its summary out.

Pure in effect: the same kind and data give the same summary wherever they run (CPU
figures aside), so a run can be retried on another worker or run again alone.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

from . import simulate
from .campaign_spec import build_run_configs

TIMING_KEYS = ("cpu_s", "cpu_per_simulated_s", "cpu_share", "timing_us", "max_wake_lateness_ms", "external_stall",
               "emulator_reply_latency_us", "telemetry")


def run_one(kind: str, data: dict) -> dict:
    """The run's summary (as `abs-hil simulate` or `simulate --experiment` writes it)."""
    if kind == "sil":
        summary, _trace = simulate.run(build_run_configs(kind, data))
        return summary
    from .experiment import run_experiment
    hil_cfg, emulator_cfg = build_run_configs(kind, data)
    folder = Path(tempfile.mkdtemp(prefix="campaign-run-"))
    try:
        run_experiment(hil_cfg, emulator_cfg, folder, rerun={"mode": "off"})
        return json.loads((folder / "summary.json").read_text())
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def comparable(summary: dict) -> dict:
    """The summary without what depends on the machine and the moment (CPU, timing)."""
    return {k: v for k, v in summary.items() if k not in TIMING_KEYS}
