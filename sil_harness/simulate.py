"""`abs-hil simulate`: the closed loop at the sample time, controller against rig physics."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from abs_hil.analysis.figures import write_figures
from abs_hil.analysis.metrics import segment_metrics
from abs_hil.analysis.verdict import failed_text, missed_expectations, with_verdict
from abs_hil.control.controller import SlipController, departures_from_paper
from abs_hil.control.estimator import SlipEstimator
from abs_hil.exitcodes import EXIT_EXPECTATIONS, EXIT_OK, EXIT_USAGE
from abs_hil.records.rows import SilRow, controller_fields
from abs_hil.records.runs import default_run_dir, format_summary, with_controller_mode
from abs_hil.records.trace import Trace
from abs_hil.runtime.rerun_options import RerunOptions
from abs_hil.safety.supervisor import Phase
from firmware_protocol.contract import Standstill
from firmware_protocol.files import write_text_atomic
from firmware_protocol.run_files import SUMMARY, TRACE_CSV
from firmware_protocol.yamlconfig import ConfigError, load_with_sets
from rig_sim.actuator import BrakeActuator, BrakeActuatorConfig
from rig_sim.encoder import encoder_count
from rig_sim.physics import RigPhysics
from rig_sim.plant import load_plant
from rig_sim.road import RoadSchedule

from .config import SilConfig
from .ideal import sil_ideal_stop_m


def run(cfg: SilConfig) -> tuple[dict, Trace]:
    """Simulate the scenario; return the summary and the per-cycle trace."""
    period = cfg.period_s
    sc = cfg.scenario
    paper = cfg.fidelity == "paper"
    plant = load_plant(cfg.plant.params)
    params = plant.params
    schedule = RoadSchedule(sc.roads, plant.curve)
    rig = RigPhysics(params, schedule.curve, plant.drive, substeps=cfg.plant.substeps, direct_brake=paper)
    rig.reset(sc.initial_speed_mps / params.wheel_radius_m, sc.initial_speed_mps / params.road_radius_m)
    actuator = BrakeActuator(params, BrakeActuatorConfig(
        duty_clamp=cfg.plant.duty_clamp, quantise=cfg.plant.quantise_duty,
        dead_time_ms=cfg.plant.dead_time_ms))
    estimator = SlipEstimator(cfg.estimator, period)
    # The encoders' speeds are known at brake start (the rig has just been spun up).
    estimator.reset(rig.state.wheel_omega_radps, rig.state.road_omega_radps)
    controller = SlipController(cfg.controller, period)
    tables = cfg.reference_tables()
    full_duty = cfg.controller.brake.duty_clamp
    full_torque = cfg.controller.brake.max_torque_nm

    trace = Trace(SilRow._fields)
    pending_duty = 0.0
    standstill = Standstill()
    stop_time = None
    max_slip_abs = 0.0
    cpu0 = time.process_time()
    steps_max = round(sc.max_time_s / period)
    for k in range(steps_max + 1):
        t = k * period
        schedule.update(t, rig.road_distance_m)
        rig.road = schedule.curve
        slip_rate = None  # paper fidelity: the PD differences the exact slip
        if paper:
            slip, road_speed = rig.slip, rig.road_speed_mps
        else:
            slip = estimator.update(encoder_count(rig.state.wheel_angle_rad),
                                    encoder_count(rig.state.road_angle_rad))
            road_speed = estimator.road_speed_mps
            slip_rate = estimator.slip_rate_per_s
        slip_ref = tables[schedule.road].slip_ref(road_speed)
        abs_on = road_speed >= sc.abs_min_speed_mps
        if abs_on:
            duty = controller.update(slip_ref, slip, slip_rate, road_speed)
            torque_cmd = controller.brake_torque_nm
            max_slip_abs = max(max_slip_abs, rig.slip)
        else:
            duty, torque_cmd = full_duty, full_torque
        st = rig.state
        trace.append(SilRow(t, (Phase.ABS if abs_on else Phase.FULL_BRAKE).name, schedule.road,
                            st.wheel_omega_radps, st.road_omega_radps, road_speed, rig.road_speed_mps, rig.slip,
                            slip, slip_ref, duty, st.brake_torque_nm, rig.road_distance_m,
                            *controller_fields(controller, abs_on)))
        if standstill.update(encoder_count(rig.state.road_angle_rad)):  # the rig's STOPPED criterion
            stop_time = t - standstill.held_ticks * period  # when the wheel came to rest
            break
        if not sc.run_to_standstill and t + period > sc.duration_s + 1e-9:
            break
        if paper:
            rig.step(period, torque_cmd)
        else:
            # One cycle of transport delay: this command reaches the brake next period.
            rig.step(period, actuator.command(pending_duty))
            pending_duty = duty
    cpu = time.process_time() - cpu0
    return with_verdict(_summary(cfg, trace, stop_time, max_slip_abs, cpu), cfg.expect), trace


def _summary(cfg: SilConfig, trace: Trace, stop_time: float | None, max_slip_abs: float, cpu_s: float) -> dict:
    t = trace.column("t_s")
    duration = float(t[-1]) if len(t) else 0.0
    segments = segment_metrics(t, trace.column("road"), trace.column("slip_true"),
                               trace.column("slip_ref"), trace.column("tau_c"),
                               trace.column("tau"), trace.column("tau_brake"), cfg.scenario.duration_s)
    stop_distance = float(trace.column("road_distance_m")[-1]) if stop_time is not None else None
    ideal = sil_ideal_stop_m(cfg)
    return {
        "controller": cfg.controller.mode,
        "fidelity": cfg.fidelity,
        "learning_law": cfg.controller.nffc.learning.law,
        "controller_departures_from_paper": departures_from_paper(cfg.controller),
        "params": cfg.plant.params,
        "speed_conversion": cfg.estimator.distance_conversion if cfg.fidelity == "rig" else "exact",
        "cycles": len(t),
        "scenario_duration_s": cfg.scenario.duration_s,
        "sliding_slope_per_s": cfg.controller.sliding_slope_per_s,
        "duration_s": duration,
        "stop_time_s": stop_time,
        "stop_distance_m": stop_distance,
        "ideal_stop_distance_m": round(ideal, 3),
        "stop_distance_ratio": round(stop_distance / ideal, 4) if stop_distance is not None else None,
        "distance_m": float(trace.column("road_distance_m")[-1]),
        "max_slip_while_abs": max_slip_abs,
        "estimator": _estimator_errors(trace) if cfg.fidelity == "rig" else None,
        "segments": segments,
        "mf_at_scenario_end": _mf_params(trace, cfg.scenario.duration_s),
        "cpu_s": round(cpu_s, 3),
        "cpu_per_simulated_s": round(cpu_s / duration, 3) if duration else None,
    }


def _mf_params(trace: Trace, t_s: float) -> dict:
    """Unnormalised MF centres and widths (e's three, then de/dt's), as Figs. 9-10 report them."""
    i = min(int(np.searchsorted(trace.column("t_s"), t_s)), len(trace.rows) - 1)
    row = dict(zip(trace.columns, trace.rows[i], strict=True))
    return {"t_s": row["t_s"],
            "centres": [round(row[f"mf_c{k}"], 4) for k in range(1, 7)],
            "widths": [round(row[f"mf_sigma{k}"], 4) for k in range(1, 7)]}


def _estimator_errors(trace: Trace) -> dict:
    """The speed and slip estimates against the physics' truth, over the ABS phase."""
    abs_on = trace.column("phase") == Phase.ABS.name
    slip_err = (trace.column("slip_est") - trace.column("slip_true"))[abs_on]
    speed_err = (trace.column("road_speed_mps") - trace.column("road_speed_true_mps"))[abs_on]
    return {
        "slip_rms_error": float(np.sqrt(np.mean(slip_err ** 2))),
        "slip_max_error": float(np.max(np.abs(slip_err))),
        "road_speed_rms_error_mps": float(np.sqrt(np.mean(speed_err ** 2))),
    }


def write_run(out_dir: Path, summary: dict, trace: Trace, figures: bool = True) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    trace.write_csv(out_dir / TRACE_CSV)
    if figures:
        write_figures(trace.as_columns(), out_dir, summary)
    write_text_atomic(out_dir / SUMMARY, json.dumps(summary, indent=2) + "\n")


def run_from_args(args: argparse.Namespace) -> int:
    """The `abs-hil simulate` command (found by abs_hil through an entry point)."""
    if args.experiment:
        return _experiment_from_args(args)
    try:
        cfg = load_with_sets(SilConfig, args.config or "configs/paper_sim.yaml", args.set)
    except ConfigError as exc:
        print(f"abs-hil simulate: {exc}", file=sys.stderr)
        return EXIT_USAGE
    cfg = with_controller_mode(cfg, args.controller)
    out = Path(args.out) if args.out else default_run_dir("simulate")
    summary, trace = run(cfg)
    write_run(out, summary, trace, figures=not args.no_figures)
    if args.rerun != "off":
        _record(trace, out, args, cfg)
    print(format_summary(summary))
    print(f"run folder: {out}")
    if missed_expectations(summary):
        print(f"abs-hil simulate: {failed_text(summary['verdict'])}", file=sys.stderr)
        return EXIT_EXPECTATIONS
    return EXIT_OK


def _record(trace: Trace, out: Path, args: argparse.Namespace, cfg: SilConfig) -> None:
    """The SIL run's recording: the same dashboard as a HIL run, written once at the end."""
    from abs_hil.runtime.dashboard import Dashboard
    cols = trace.as_columns()
    dash = Dashboard(args.rerun, out, args.rerun_url, sliding_slope_per_s=cfg.controller.sliding_slope_per_s)
    dash.send(cols)
    dash.close()


def _experiment_from_args(args: argparse.Namespace) -> int:
    from abs_hil.analysis.summary_text import format_hil_summary
    from abs_hil.config import load as load_hil

    from .emulator_config import emulator_config
    from .experiment import run_experiment
    try:
        cfg = load_hil(args.config, args.set)
        emu = emulator_config(cfg, (args.config or "the built-in config") + (" with --set" if args.set else ""))
    except ConfigError as exc:
        print(f"abs-hil simulate: {exc}", file=sys.stderr)
        return EXIT_USAGE
    cfg = with_controller_mode(cfg, args.controller)
    out = Path(args.out) if args.out else default_run_dir("experiment")
    outcome = run_experiment(cfg, emu, out, rerun=RerunOptions(mode=args.rerun, url=args.rerun_url))
    code, summary = outcome.code, outcome.summary
    print(format_hil_summary(summary))
    print(f"run folder: {out}")
    if code == EXIT_EXPECTATIONS:
        print(f"abs-hil simulate: {failed_text(summary['verdict'])}", file=sys.stderr)
    return code
