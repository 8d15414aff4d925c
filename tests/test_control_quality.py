"""Control quality on the rig (issue: the NFFC takes over, no chatter, close to the limit).

The bounds are pinned on the deterministic runs: the lockstep experiment in-process and
the SIL. The realtime run is checked by the bench, not here.
"""

import json

import numpy as np
import pytest

from abs_hil.analysis.metrics import moving_average, segment_metrics
from abs_hil.control.controller import ControllerConfig, PIDConfig, SlipController
from abs_hil.control.lag import LagCompensation, LagCompensator
from abs_hil.control.relay import SlipRelay
from rig_sim.friction import road_curve
from rig_sim.ideal import ideal_stop
from rig_sim.params import param_set

from helpers import ROOT, run_cli


def _experiment_ref(t_s, _road, _speed):
    return 0.10 if t_s < 0.6 else 0.1875


def test_the_ideal_stop_of_perfect_tracking_counts_the_brake_lag():
    p = param_set("maker")
    args = (p, road_curve("rig"), 70 / 3.6, _experiment_ref, 3.0, p.brake_torque_nm(1.0))
    lagged, direct = ideal_stop(*args), ideal_stop(*args, direct_brake=True)
    assert 14.4 < lagged.distance_m < 14.8          # the estimate: 14.6-14.7 m
    assert 14.0 < direct.distance_m < 14.35         # and 14.2 m without the lag
    assert lagged.distance_m > direct.distance_m


def _independent_ideal_stop_m(p, curve, v0, ref_of_t, v_min, full_nm, h=1e-4) -> float:
    """Perfect tracking computed from its definition, on its own: full torque through the
    brake's lag until the slip reaches the reference; then the slip held exactly, the road
    wheel's deceleration solved from both wheels' equations under r1 x1 = (1 - ref) r2 x2 and
    integrated continuously (midpoint, 0.1 ms; rig_sim/ideal.py holds it step by step, 1 ms,
    setting the upper wheel on it each step); below v_min full torque to the stop."""
    from firmware_protocol.contract import STANDSTILL_SPEED_RADPS
    from rig_sim.physics import RigPhysics
    rig = RigPhysics(p, curve)
    f, mu, r1, r2 = rig.derivatives, curve.mu, p.wheel_radius_m, p.road_radius_m
    rig.reset(v0 / r1, v0 / r2)
    st = rig.state

    def held(x2: float, ref: float) -> tuple[float, float]:
        x1 = (1 - ref) * r2 * x2 / r1
        (a1, a2, _), (b1, b2, _) = f(x1, x2, 0.0, mu, 0.0, 0.0), f(x1, x2, 1.0, mu, 1.0, 0.0)  # affine in M1
        m1 = ((1 - ref) * r2 * a2 - r1 * a1) / (r1 * (b1 - a1) - (1 - ref) * r2 * (b2 - a2))
        m1 = min(max(m1, 0.0), full_nm)
        return a2 + (b2 - a2) * m1, m1

    t = distance = 0.0
    holding = None
    while st.road_omega_radps > STANDSTILL_SPEED_RADPS:  # the firmware's standing, as rig_sim/ideal.py
        above_min = r2 * st.road_omega_radps >= v_min
        ref = ref_of_t(t)
        if above_min and holding == ref:
            x2 = st.road_omega_radps
            mid = x2 + 0.5 * h * held(x2, ref)[0]
            rate, m1 = held(mid, ref)
            st.road_omega_radps = x2 + h * rate
            st.wheel_omega_radps, st.brake_torque_nm = (1 - ref) * r2 * st.road_omega_radps / r1, m1
            distance += h * r2 * mid
        else:
            before = rig.road_distance_m
            rig.step(h, full_nm)
            distance += rig.road_distance_m - before
            if above_min and rig.slip >= ref:
                holding = ref
        t += h
    return distance


@pytest.mark.parametrize("road, speed_mps", [("rig", 70 / 3.6), ("rig", 15.0), ("compact_snow", 19.4)])
def test_the_ideal_stop_is_within_half_a_percent_of_an_independent_calculation(road, speed_mps):
    # Deterministic; 2026-12-17: -0.07 %, -0.05 %, -0.45 % (on compact snow the stepped reference 0.1875
    # is past the curve's peak, where holding it step by step and continuously differ most).
    p = param_set("maker")
    args = (p, road_curve(road), speed_mps, _experiment_ref, 3.0, p.brake_torque_nm(1.0))
    ideal = ideal_stop(*args).distance_m
    independent = _independent_ideal_stop_m(p, road_curve(road), speed_mps, lambda t: _experiment_ref(t, road, 0),
                                             3.0, p.brake_torque_nm(1.0))
    assert abs(ideal / independent - 1) < 0.005, (ideal, independent)


def test_the_ideal_stop_is_shorter_on_a_grippier_road():
    p = param_set("maker")
    on = {road: ideal_stop(p, road_curve(road), 19.4, _experiment_ref, 3.0, p.brake_torque_nm(1.0)).distance_m
          for road in ("rig", "compact_snow")}
    assert on["rig"] < on["compact_snow"]


def test_sil_runs_of_one_scenario_with_other_gains_share_its_ideal_stop_and_other_scenarios_do_not():
    from dataclasses import replace

    from sil_harness.config import load
    from sil_harness.ideal import _sil_ideal_stop_m, sil_ideal_stop_m
    cfg = load(str(ROOT / "configs/paper_sim.yaml"))
    _sil_ideal_stop_m.cache_clear()
    first = sil_ideal_stop_m(cfg)
    other_gains = replace(cfg, controller=replace(cfg.controller, kp_nm=2 * cfg.controller.kp_nm))
    assert sil_ideal_stop_m(other_gains) == first and _sil_ideal_stop_m.cache_info().hits == 1
    slower = replace(cfg, scenario=replace(cfg.scenario, initial_speed_mps=15.0))
    assert sil_ideal_stop_m(slower) < first and _sil_ideal_stop_m.cache_info().misses == 2


def test_hil_runs_on_one_plant_from_one_speed_share_their_ideal_stop_and_other_plants_do_not():
    from abs_hil.config import HilConfig
    from sil_harness.ideal import _hil_ideal_stop, hil_ideal_stop
    plant = {"params": "maker", "road": "rig", "duty_clamp": 1.0, "min_speed_kmh": 10.0}
    _hil_ideal_stop.cache_clear()
    first = hil_ideal_stop(HilConfig(), plant, 15.0)
    first["ideal_stop_distance_m"] = -1.0  # the caller's copy: the cached stop is unchanged
    again = hil_ideal_stop(HilConfig(), dict(reversed(plant.items())), 15.0)
    assert again["ideal_stop_distance_m"] > 0 and _hil_ideal_stop.cache_info().hits == 1
    snow = hil_ideal_stop(HilConfig(), {**plant, "road": "compact_snow"}, 15.0)
    assert snow["ideal_stop_distance_m"] > again["ideal_stop_distance_m"] and _hil_ideal_stop.cache_info().misses == 2


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    out = tmp_path_factory.mktemp("quality") / "run"
    result = run_cli("abs-hil", "simulate", "--experiment", "--out", str(out), "--no-figures", "--rerun", "off")
    assert result.returncode == 0, result.stderr[-2000:]
    return json.loads((out / "summary.json").read_text()), result.stdout, out


def test_the_lockstep_experiment_tracks_within_3_x_its_measured_error_and_the_nffc_carries_the_brake(experiment):
    summary = experiment[0]
    assert [s["road"] for s in summary["segments"]] == ["slip_ref", "slip_ref_stepped"]
    # Deterministic: 3 x the worst phase's slip RMS, 0.00108, and PD share, 0.0264 (2026-12-17).
    for seg in summary["segments"]:
        assert seg["slip_rms_error"] <= 0.0032, seg
        assert seg["pd_share"] <= 0.079, seg


def test_the_lockstep_experiment_does_not_chatter(experiment):
    for seg in experiment[0]["segments"]:
        assert seg["chatter_nm"] <= 0.3, seg


def test_the_lockstep_experiment_stops_within_1_percent_of_the_ideal(experiment):
    summary, stdout, _ = experiment
    assert summary["ideal_model"].startswith("maker parameters, road rig")
    ratio = summary["stop_distance_m"] / summary["ideal_stop_distance_m"]
    assert summary["stop_distance_ratio"] == pytest.approx(ratio, rel=1e-3)
    # The ideal holds the reference; a slip a little above a reference below the friction
    # peak brakes harder than that, so a ratio a little under 1 is no error.
    assert 0.99 <= summary["stop_distance_ratio"] <= 1.01
    assert "x the ideal" in stdout


def test_braking_starts_on_the_estimate_and_the_drive_stays_on_until_the_firmware_switches(experiment):
    from abs_hil.records.trace import read_csv
    trace = read_csv(experiment[2] / "trace.csv")
    abs_rows = [i for i, p in enumerate(trace["phase"]) if p == "ABS"]
    first = abs_rows[0]
    assert trace["fw_state"][first] == "SPIN_UP"  # before the next RigStatus said BRAKING
    for i in abs_rows:
        assert trace["drive_duty"][i] == (1.0 if trace["fw_state"][i] == "SPIN_UP" else 0.0)
        assert trace["brake_duty"][i] > 0.0 or trace["fw_state"][i] != "SPIN_UP"


def test_sil_at_rig_fidelity_stays_within_one_and_a_half_times_the_hil_bounds(tmp_path):
    out = tmp_path / "rig"
    result = run_cli("abs-hil", "simulate", "--config", "configs/rig_sim.yaml", "--out", str(out), "--no-figures",
                     "--rerun", "off")
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert 1.0 <= summary["stop_distance_ratio"] <= 1.015
    assert [s["road"] for s in summary["segments"]] == ["rough_ice", "compact_snow", "dry_asphalt"]
    # Deterministic; within 3 x the worst road's figures of 2026-12-17: slip RMS 0.0065, PD share
    # 0.068, chatter 0.36 N m.
    for seg in summary["segments"]:
        assert seg["slip_rms_error"] <= 0.0075, seg
        assert seg["pd_share"] <= 0.15, seg
        assert seg["chatter_nm"] <= 0.45, seg


def test_the_relay_switches_once_per_crossing_of_its_band():
    relay = SlipRelay(band=0.02, on_torque_nm=9.0)
    errors = [0.05, 0.005, -0.005, -0.011, -0.005, 0.005, 0.011, 0.0]
    assert [relay.update(e) for e in errors] == [9.0, 9.0, 9.0, 0.0, 0.0, 0.0, 9.0, 9.0]


def test_the_pid_integral_holds_while_the_brake_is_saturated():
    ctl = SlipController(ControllerConfig(mode="pid", pid=PIDConfig(kp_nm=500.0, ki_nm_per_s=1000.0, kd_nms=0.0)),
                         0.001)
    for _ in range(100):
        ctl.update(0.2, 0.0)  # error 0.2: kp e = 100 N m, far above the brake's limit
    assert ctl.brake_torque_nm == ctl.max_torque_nm
    assert ctl.integral_nm == 0.0
    for _ in range(100):
        ctl.update(0.2, 0.199)  # small error, unsaturated: it integrates
    assert ctl.integral_nm == pytest.approx(100 * 0.001 * 1000.0 * 0.001, rel=1e-6)


def test_the_lag_compensated_brake_reaches_a_step_in_its_closed_lag_not_its_own():
    period = 0.001
    comp = LagCompensator(LagCompensation(actuator_lag_s=0.048, closed_lag_s=0.012, transport_periods=0), period,
                          max_torque_nm=100.0)
    brake = 0.0  # the real first-order lag, 48 ms
    for k in range(1, 200):  # noqa: B007 (k is read after the loop)
        cmd = comp.command(5.0)
        brake += period / (0.048 + period) * (cmd - brake)
        if brake >= 5.0 * (1 - 1 / 2.718281828):
            break
    assert 0.008 <= k * period <= 0.016   # about Tc = 12 ms, not 48
    assert comp.model_torque_nm == pytest.approx(brake, rel=1e-9)


def test_a_road_segment_shorter_than_the_chatter_window_still_has_its_figures():
    # A run that faults 6 ms into ABS: one segment of 6 cycles, under the 50 ms window.
    t = np.arange(6) * 0.001
    tau = np.array([1.0, 2.0, 1.0, 2.0, 1.0, 2.0])
    (segment,) = segment_metrics(t, np.array(["rig"] * 6), np.full(6, 0.1), np.full(6, 0.1), tau * 0.1, tau, tau,
                                 t_end_s=1.0)
    assert segment["slip_rms_error"] == 0.0 and 0.4 < segment["chatter_nm"] < 0.6  # a 1 N m square wave
    assert np.allclose(moving_average(np.full(6, 3.0), 0.05, t), 3.0)


def test_the_lag_model_follows_the_brake_through_cycles_a_late_loop_skipped():
    period, lag_s = 0.001, 0.048
    comp = LagCompensator(LagCompensation(actuator_lag_s=lag_s, closed_lag_s=0.024, transport_periods=1), period,
                          max_torque_nm=100.0)
    brake, in_flight, applied = 0.0, [0.0], 0.0  # the real brake: one period of transport, then the lag
    skips = {30: 4, 31: 1, 45: 10}  # at these commands the loop is then held off for that many cycles
    for n in range(60):
        applied = comp.command(5.0 + (n % 7), periods=1 + skips.get(n - 1, 0))
        for _ in range(1 + skips.get(n, 0)):  # the firmware keeps the last command while none comes
            in_flight.append(applied)
            brake += period / (lag_s + period) * (in_flight.pop(0) - brake)
        if n not in skips:  # (a skip is caught up at the next command, when the loop knows of it)
            assert comp.model_torque_nm == pytest.approx(brake, rel=1e-12), n


@pytest.mark.slow
def test_compare_runs_every_controller_on_every_scenario_and_the_nffc_stops_within_1_percent_of_the_best(tmp_path):
    from abs_hil.control.controller import CONTROLLER_MODES
    from sil_harness.compare import SCENARIOS, table
    out = tmp_path / "compare"
    result = run_cli("abs-hil", "compare", "--out", str(out), "--quiet", timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    rows = table(out)
    assert len(rows) == len(SCENARIOS) * len(CONTROLLER_MODES)
    assert (out / "compare.png").stat().st_size > 10_000
    assert "| scenario | controller | slip RMS | PD share | chatter [N m] | stop / ideal |" in result.stdout
    for scenario in SCENARIOS:
        group = {r["controller"]: r for r in rows if r["scenario"] == scenario.name}
        best = min(r["stop_distance_ratio"] for r in group.values())
        assert group["nffc+pd"]["stop_distance_ratio"] <= 1.01 * best, scenario.name
        assert group["nffc+pd"]["slip_rms"] < group["pd"]["slip_rms"] / 5, scenario.name
        assert group["nffc+pd"]["slip_rms"] < group["relay"]["slip_rms"], scenario.name


def test_a_road_change_mid_brake_shows_in_the_emulators_truth(tmp_path):
    cfg = tmp_path / "hil.yaml"
    emu = tmp_path / "emulator.yaml"
    emu.write_text("rig:\n  road_after: compact_snow\n  road_change_after_m: 4.0\n")
    cfg.write_text(f"emulator:\n  config: {emu}\n")
    out = tmp_path / "run"
    result = run_cli("abs-hil", "simulate", "--experiment", "--config", str(cfg), "--out", str(out),
                     "--no-figures", "--rerun", "off")
    assert result.returncode == 0, result.stderr[-2000:]
    from abs_hil.records.trace import read_csv
    truth = read_csv(out / "truth.csv")
    roads = truth["road"]
    change = next(i for i in range(len(roads)) if roads[i] != roads[0])
    braking = next(i for i in range(len(roads)) if truth["state"][i] == "BRAKING")
    assert roads[0] == "rig" and roads[-1] == "compact_snow"
    assert truth["road_distance_m"][change] - truth["road_distance_m"][braking] == pytest.approx(4.0, abs=0.05)
    summary = json.loads((out / "summary.json").read_text())
    assert "then compact_snow after 4 m" in summary["ideal_model"]
