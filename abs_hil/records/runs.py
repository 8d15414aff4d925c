"""Run folders, the command-line overrides every run command shares, and the run summary."""

from __future__ import annotations

import dataclasses
import datetime as _dt
from pathlib import Path
from typing import Any, Protocol, TypeVar, cast

from abs_hil.control.controller import ControllerConfig, ControllerMode


class _HasController(Protocol):
    @property
    def controller(self) -> ControllerConfig: ...


AnyConfig = TypeVar("AnyConfig", bound=_HasController)  # a HilConfig or sil_harness's SilConfig


def default_run_dir(kind: str, root: str | Path = "runs") -> Path:
    """A new folder runs/YYYYmmdd-HHMMSS-kind (suffixed if that second is taken)."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{stamp}-{kind}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def with_controller_mode(cfg: AnyConfig, mode: str | None) -> AnyConfig:
    """`cfg` (a HIL or SIL config) with `--controller MODE` applied, if given."""
    if not mode:
        return cfg
    controller = dataclasses.replace(cfg.controller, mode=cast(ControllerMode, mode))  # which validates it
    return cast(AnyConfig, dataclasses.replace(cast(Any, cfg), controller=controller))


def format_summary(summary: dict) -> str:
    lines = [f"controller {summary['controller']}  fidelity {summary['fidelity']}  "
             f"learning law {summary.get('learning_law', '-')}  cycles {summary['cycles']}  "
             f"simulated {summary['duration_s']:.3f} s"]
    lines.append(f"{'road':14s} {'t_start':>8s} {'t_end':>8s} {'slip_ref':>9s} {'rms_err':>9s} {'pd_share':>9s}")
    for seg in summary["segments"]:
        share = "-" if seg["pd_share"] is None else f"{seg['pd_share']:.4f}"
        lines.append(f"{seg['road']:14s} {seg['t_start_s']:8.3f} {seg['t_end_s']:8.3f} "
                     f"{seg['slip_ref']:9.4f} {seg['slip_rms_error']:9.2e} {share:>9s}")
    if summary.get("stop_distance_m") is not None:
        lines.append(f"stopped after {summary['stop_time_s']:.3f} s, stop distance {summary['stop_distance_m']:.2f} m"
                     f" = {summary['stop_distance_ratio']:.3f} x the ideal {summary['ideal_stop_distance_m']:.2f} m")
    if summary.get("cpu_per_simulated_s") is not None:
        lines.append(f"CPU {summary['cpu_s']:.2f} s, {summary['cpu_per_simulated_s']:.3f} s per simulated second")
    return "\n".join(lines)
