"""`rig-sim fit` as a user runs it: the refusals (one line, exit 2, nothing written), the
rules it fits by (residuals from the bus alone), and the recovery of a plant it does not
know from `abs-hil identify`'s runs against the emulator."""

import dataclasses
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from firmware_protocol.contract import KMH
from rig_sim.bus_record import BadRunFolder, read_bus_record
from rig_sim.fit import (
    BRAKE,
    CURVE,
    FITTED,
    JUMP_INDEX,
    REALTIME_INTERVAL_FLOORS,
    Residuals,
    coordinates,
    peak_of,
    plant_with,
    values,
)
from rig_sim.plant import load_plant
from rig_sim.torque_points import brake_samples, curve_samples, fit_brake, joined
from sil_harness.identify_bench import BRAKE_MAP_RUNS as MAP_RUNS_AND_HELD_OUT
from sil_harness.identify_bench import BRAKE_NAMES
from sil_harness.random_plants import brake_at_base

from helpers import MOVED_RIG, ROOT, hil_config, realtime_run, run_cli, shared_identification, yaml_config


@pytest.fixture(scope="module")
def moved_identification():
    """abs-hil identify in lockstep against the emulator running a plant the fit does not know:
    the suite's one identification of it."""
    result, out = shared_identification("moved")
    assert result.returncode == 0, result.stderr[-2000:]
    return out


@pytest.mark.slow
def test_the_model_replays_a_run_to_within_its_counts_quantisation_on_the_plant_that_made_it(moved_identification):
    # The fit's model of the rig, fed the run's commands at the times they were answered: at
    # the true parameters every count is the model's angle rounded down, until the firmware's
    # first switch. There the core switches on road counts over its 10-tick window and the
    # model on its speed, some ticks apart (docs/firmware.md): only up to it is the model exact.
    rec = read_bus_record(moved_identification / "brake_ramps")
    from rig_sim.fit import measured_speeds, simulate
    wheel, road = simulate(load_plant(str(MOVED_RIG)), rec)
    _, road_radps = measured_speeds(rec)
    spin_up_radps = rec.spin_up_speed_kmh * KMH / load_plant(str(MOVED_RIG)).params.road_radius_m
    first_switch = int(np.argmax(road_radps >= 0.95 * spin_up_radps))
    assert first_switch > 500  # a spin-up of its own before it: at least half a second to compare
    for model, counts in ((wheel, rec.wheel_counts), (road, rec.road_counts)):
        offset = (model - counts)[:first_switch]
        assert offset.min() >= -1e-6 and offset.max() < 1.0 + 1e-6


@pytest.mark.slow
def test_the_residuals_are_at_the_noise_floor_at_the_truth_and_far_above_it_elsewhere(moved_identification):
    records = [read_bus_record(moved_identification / n) for n in ("coast_down", "brake_steps")]
    manual = load_plant("manual")
    fun = Residuals(manual, records)
    truth = coordinates(load_plant(str(MOVED_RIG)), manual)
    rms_truth = float(np.sqrt(np.mean(fun(truth) ** 2)))
    rms_manual = float(np.sqrt(np.mean(fun(coordinates(manual, manual)) ** 2)))
    # Measured: 0.28 counts at the truth, the counts' quantisation 1/sqrt(12) = 0.289, with each
    # window's start taken out (0.98 with the starts' speeds from the counts), 96 at manual.
    assert rms_truth < 0.32 and rms_manual > 100 * rms_truth


@pytest.mark.slow
def test_the_fit_never_opens_the_emulators_truth(moved_identification, tmp_path):
    run = tmp_path / "brake_steps"
    shutil.copytree(moved_identification / "brake_steps", run)
    # A folder where the file was: opening it fails, also as root (CI runs as root, so a
    # chmod 0 would not stop a read).
    (run / "truth.csv").unlink()
    (run / "truth.csv").mkdir()
    assert read_bus_record(run).commands  # what it reads is can.log and config.yaml alone


@pytest.mark.slow
def test_the_records_of_a_lockstep_identification_are_not_marked_realtime(moved_identification):
    # (The realtime identification's test asserts the other side and the lag's wider interval.)
    assert not any(read_bus_record(moved_identification / n).realtime for n in MAP_RUNS_AND_HELD_OUT)


@pytest.mark.slow
def test_a_folder_that_is_not_an_identification_run_is_refused_in_one_line(moved_identification, tmp_path):
    abs_run = tmp_path / "abs"
    shutil.copytree(moved_identification / "spin_up", abs_run)
    cfg = abs_run / "config.yaml"
    cfg.write_text(cfg.read_text().replace("program: spin_up", "program: abs"))
    out = tmp_path / "params.yaml"
    result = run_cli("rig-sim", "fit", str(abs_run), str(moved_identification / "validation"), "--out", str(out))
    assert result.returncode == 2 and not out.exists()
    assert result.stderr.count("\n") == 1 and "not an identification experiment" in result.stderr


@pytest.mark.slow
@pytest.mark.parametrize("damage", ["missing", "cut", "corrupt"])
def test_a_damaged_can_log_is_refused_in_one_line_and_nothing_is_written(moved_identification, tmp_path, damage):
    run = tmp_path / "run"
    shutil.copytree(moved_identification / "spin_up", run)
    log = run / "can.log"
    if damage == "missing":
        log.unlink()
    elif damage == "cut":
        log.write_text(log.read_text()[:-20])
    else:
        lines = log.read_text().splitlines()
        lines[500] = "(0.0) can0 100#ZZ T"
        log.write_text("\n".join(lines) + "\n")
    out = tmp_path / "params.yaml"
    result = run_cli("rig-sim", "fit", str(run), str(moved_identification / "validation"), "--out", str(out))
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "can.log" in result.stderr and not out.exists()


@pytest.mark.slow
def test_a_fit_without_a_held_out_run_or_onto_an_existing_file_is_refused(moved_identification, tmp_path):
    out = tmp_path / "params.yaml"
    result = run_cli("rig-sim", "fit", str(moved_identification / "spin_up"), "--out", str(out))
    assert result.returncode == 2 and "held-out validation run" in result.stderr and not out.exists()
    out.write_text("kept\n")
    result = run_cli("rig-sim", "fit", str(moved_identification), "--out", str(out))
    assert result.returncode == 2 and "--force" in result.stderr and out.read_text() == "kept\n"


def brake_unknown(tmp_path: Path) -> Path:
    """The recovery plant with its brake map and lag back at the manual set's: what the fit is to find."""
    import yaml
    path = tmp_path / "brake_unknown.yaml"
    path.write_text(yaml.safe_dump(brake_at_base(yaml.safe_load(MOVED_RIG.read_text()))))
    return path


@pytest.mark.slow
def test_the_fit_recovers_a_brake_map_it_does_not_know_within_two_percent(moved_identification, tmp_path):
    # The smaller budget of the recovery figure (make bench-identify has the whole one): the
    # brake's four parameters, moved 12-20 % (the jump x 4.9), from the three braking runs.
    out = tmp_path / "params.yaml"
    result = run_cli("rig-sim", "fit", *(str(moved_identification / n) for n in
                                         ("brake_steps", "brake_ramps", "brake_prbs", "validation")),
                     "--from", str(brake_unknown(tmp_path)), "--only", ",".join(BRAKE_NAMES), "--out", str(out),
                     timeout=900)
    assert result.returncode == 0, result.stdout + result.stderr
    fitted, truth = load_plant(str(out)), load_plant(str(MOVED_RIG))
    for p, f, t in zip(FITTED, values(fitted), values(truth), strict=True):
        # Measured: gain +0.03 %, offset +0.04 %, jump -0.9 %, lag -0.7 %; the rest as given.
        assert abs(f / t - 1) < (0.02 if p.name in BRAKE_NAMES else 1e-9), (p.name, f, t)
    assert abs(fitted.params.brake_dead_zone_duty / truth.params.brake_dead_zone_duty - 1) < 0.005
    wheel, road = (float(x) for x in re.search(r"wheel speed ([\d.]+) %, road speed ([\d.]+) %",
                                               result.stdout).groups())
    assert wheel >= 98.0 and road >= 98.0  # measured 99.94 and 99.94


@pytest.mark.realtime
def test_a_realtime_identification_gives_the_brake_map_back_within_two_percent(tmp_path):
    # Realtime is identify's default and a rig's only clock: commands at jittered times, sent
    # late after this VM's stalls, replies lost meanwhile. The suite's short form: the brake
    # ramps and the held-out run (35 s of rig time) and the brake's four parameters. (The
    # steps alone and the map's three with the lag held at the truth gave the gain +15 %,
    # even in lockstep: the steps do not separate gain and offset.) Every parameter from
    # every run is make bench-identify's (docs/results.md).
    emulator = yaml_config(tmp_path, "configs/emulator.yaml", "emulator.yaml", rig__params=str(MOVED_RIG))
    attempts = []

    def identify():
        out = tmp_path / f"id{len(attempts)}"
        attempts.append(out)
        result = run_cli("abs-hil", "identify", "--config", str(hil_config(tmp_path)), "--set",
                         f"emulator.config={emulator}", "--clock", "realtime", "--rerun", "off", "--quiet",
                         "--experiments", ",".join(MAP_RUNS_AND_HELD_OUT), "--out", str(out), timeout=600)
        runs = json.loads((out / "identify.json").read_text())["runs"] if (out / "identify.json").exists() else []
        ended = next((r for r in runs if r["result"] != "STOPPED"), None)
        summary = json.loads((out / ended["folder"] / "summary.json").read_text()) if ended else {"result": "STOPPED"}
        return result, summary, out

    result, summary, out = realtime_run("a realtime identification", identify,
                                        rerun_if=lambda summary: summary["result"] != "STOPPED")
    assert result.returncode == 0 and summary["result"] == "STOPPED", result.stderr[-2000:]
    assert all(read_bus_record(out / n).realtime for n in MAP_RUNS_AND_HELD_OUT)
    params = tmp_path / "params.yaml"
    fit = run_cli("rig-sim", "fit", *(str(out / n) for n in MAP_RUNS_AND_HELD_OUT), "--from",
                  str(brake_unknown(tmp_path)), "--only", ",".join(BRAKE_NAMES), "--out", str(params),
                  "--json", str(tmp_path / "fit.json"), timeout=900)
    assert fit.returncode == 0, fit.stdout + fit.stderr
    fitted, truth = load_plant(str(params)), load_plant(str(MOVED_RIG))
    said = json.loads((tmp_path / "fit.json").read_text())["parameters"]
    assert said["brake_lag_per_s"]["ci"] >= REALTIME_INTERVAL_FLOORS["brake_lag_per_s"]  # these runs were realtime
    for name in BRAKE_NAMES:
        f, t = (values(x)[[q.name for q in FITTED].index(name)] for x in (fitted, truth))
        # The 2 %; measured in realtime over 13 runs on 2026-12-25 (AMD EPYC): gain at
        # most 0.05 % off, offset 0.21 %, jump 0.006 N m. The lag moves with the commands' timing
        # in realtime: -4.2 % to +1.1 % (docs/results.md), so it is held to 5 %. A wrong brake
        # map is tens of per cent off. Whatever the error, the printed interval holds the truth.
        tolerance = 0.05 if name == "brake_lag_per_s" else 0.02
        half = said[name]["ci"] * (1.0 if name == "brake_jump_nm" else abs(f))  # relative to the value it gives
        assert abs(f - t) <= half, (name, f, t, said[name]["ci"], fit.stdout)
        assert abs(f / t - 1) < tolerance, (name, f, t, fit.stdout)
    wheel, road = (float(x) for x in re.search(r"wheel speed ([\d.]+) %, road speed ([\d.]+) %",
                                               fit.stdout).groups())
    assert wheel >= 98.0 and road >= 98.0


BRAKING_RUNS = ("brake_steps", "brake_prbs", "brake_ramps")


@pytest.mark.slow
def test_the_curves_points_from_both_wheels_decelerations_lie_on_it_both_sides_of_its_peak(moved_identification):
    truth = load_plant(str(MOVED_RIG))
    samples = joined([curve_samples(read_bus_record(moved_identification / n), truth.params) for n in BRAKING_RUNS])
    error = samples.mu(truth.params) - truth.surface.mu(samples.slip)
    peak_slip, _ = peak_of(truth)
    past = samples.slip > peak_slip + 0.03
    assert past.sum() > 1000  # measured 1 541 ms past slip 0.25: the ramps' spin-backs from a lock
    # Near the peak (0.15-0.25) the rig holds no slip: a wheel there is on its way to a lock,
    # and on the rise only steady points are taken (rig_sim/torque_points.py)
    for band in ((0.0, 0.05), (0.05, 0.15), (0.25, 0.5), (0.5, 0.9), (0.9, 1.01)):
        inside = (samples.slip > band[0]) & (samples.slip <= band[1])
        # Measured: 378-32 523 points a band, bias at most 0.0003 (0.0007 with the rise's
        # transients, 0.0017 with a quadratic over 31 ms), spread 0.0026-0.0056 of mu 0.13-0.34.
        assert inside.sum() > 300 and abs(error[inside].mean()) < 0.0008 and error[inside].std() < 0.008, band


@pytest.mark.slow
def test_the_curve_fitted_to_its_points_has_the_plants_peak(moved_identification):
    from scipy.optimize import least_squares
    truth, manual = load_plant(str(MOVED_RIG)), load_plant("manual")
    records = [read_bus_record(moved_identification / n) for n in BRAKING_RUNS]
    points = Residuals(manual, records, CURVE, curve=True, counts=False)
    points.start = coordinates(truth, manual)
    points.start[list(CURVE)] = 1.0  # the curve from the manual set's, the wheels the truth's
    fitted = plant_with(manual, points.coords(least_squares(points, np.ones(len(CURVE)), x_scale="jac").x))
    (slip, mu), (true_slip, true_mu) = peak_of(fitted), peak_of(truth)
    # Measured: peak slip +0.0004, mu -0.04 %; c1 -0.75 %, c4 -0.07 %, a -0.3 %, p +0.03 % (with
    # the rise's transients a was +1.5 %; with a quadratic over 31 ms c1 was -3.1 %, a +1.9 %).
    assert abs(slip - true_slip) < 0.005 and abs(mu / true_mu - 1) < 0.005
    for name in ("c1", "c4", "a", "p"):
        assert abs(getattr(fitted.surface, name) / getattr(truth.surface, name) - 1) < 0.02, name


@pytest.mark.slow
def test_the_brake_from_its_torque_points_is_within_two_percent_without_a_simulation(moved_identification):
    truth, manual = load_plant(str(MOVED_RIG)), load_plant("manual")
    start = dataclasses.replace(truth.params, **{k: getattr(manual.params, k) for k in (
        "brake_gain_nm", "brake_offset_nm", "brake_dead_zone_duty", "brake_lag_per_s")})
    braked = fit_brake([brake_samples(read_bus_record(moved_identification / n)) for n in BRAKING_RUNS], start)
    for name in ("brake_gain_nm", "brake_offset_nm", "brake_dead_zone_duty", "brake_lag_per_s"):
        # Measured: gain +0.2 %, offset +0.2 %, dead zone -0.02 %, lag -0.4 %.
        assert abs(getattr(braked, name) / getattr(truth.params, name) - 1) < 0.02, name


@pytest.mark.slow
def test_a_parameter_that_cannot_reach_a_part_leaves_it_unchanged(moved_identification):
    # What lets the Jacobian skip those columns' simulations: it must be exact.
    records = [read_bus_record(moved_identification / n) for n in ("coast_down", "brake_steps")]
    fun = Residuals(load_plant("manual"), records, curve=True)
    ones = coordinates(load_plant("manual"), load_plant("manual"))
    at_start = [fun.part(ones, k) for k in range(fun.parts)]
    unreached = [(i, k) for i in range(len(FITTED)) for k in range(fun.parts) if not fun.reaches(i, k)]
    assert (BRAKE[0], 0) in unreached and (BRAKE[0], 1) not in unreached  # the coast-down never brakes
    for i, k in unreached:
        moved = ones.copy()
        moved[i] *= 1.1
        assert np.array_equal(fun.part(moved, k), at_start[k]), (FITTED[i].name, k)


@pytest.mark.slow
def test_a_fit_that_does_not_converge_says_so_and_writes_nothing(moved_identification, tmp_path):
    out = tmp_path / "params.yaml"
    result = run_cli("rig-sim", "fit", str(moved_identification / "brake_prbs"),
                     str(moved_identification / "validation"), "--from", str(brake_unknown(tmp_path)),
                     "--only", "brake_lag_per_s", "--max-iterations", "1", "--out", str(out), timeout=600)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "did not converge" in result.stderr and not out.exists()


@pytest.mark.slow
def test_an_unknown_parameter_to_fit_is_refused_in_one_line(moved_identification, tmp_path):
    out = tmp_path / "params.yaml"
    result = run_cli("rig-sim", "fit", str(moved_identification), "--only", "brake_gain_nm,brake_colour",
                     "--out", str(out))
    assert result.returncode == 2 and "brake_colour unknown" in result.stderr and not out.exists()


def test_read_bus_record_names_the_folder_it_cannot_use(tmp_path):
    with pytest.raises(BadRunFolder, match="not a folder"):
        read_bus_record(tmp_path / "nowhere")
    (tmp_path / "config.yaml").write_text("experiment: {program: coast_down}\n")
    with pytest.raises(BadRunFolder, match="thresholds missing"):
        read_bus_record(tmp_path)


def test_plant_with_moves_only_the_fitted_parameters():
    manual = load_plant("manual")
    moved = plant_with(manual, 1.1 * coordinates(manual, manual))
    assert np.allclose(values(moved) / values(manual), 1.1)
    no_jump = coordinates(manual, manual)
    no_jump[JUMP_INDEX] = 0.0  # a jump of zero, which a ratio could not give: the map's start at offset / gain
    p = plant_with(manual, no_jump).params
    assert p.brake_dead_zone_duty == pytest.approx(p.brake_offset_nm / p.brake_gain_nm)
    for fixed in ("wheel_radius_m", "road_radius_m", "road_inertia_kgm2", "gravity_moment_nm", "lever_angle_deg"):
        assert getattr(moved.params, fixed) == getattr(manual.params, fixed)
    assert moved.surface.c2 == manual.surface.c2


def test_the_fitted_parameters_are_the_ones_docs_model_md_lists():
    text = (ROOT / "docs" / "model.md").read_text()
    table = text[text.index("| parameter | fitted from | why |"):text.index("| fixed: radii")]
    named = set(re.findall(r"`([a-z_0-9]+)`", table))
    assert {p.name for p in FITTED} == named - {"brake_dead_zone_duty"}  # the dead zone follows from the jump


def test_plant_with_gives_plain_floats_that_the_physics_runs_at_full_speed():
    # numpy's float64 scalars made every candidate's simulation 2.4 times slower (measured:
    # 0.47 s against 0.20 s for the PRBS run); the fit simulates some 1 400 of them.
    moved = plant_with(load_plant("manual"), 1.1 * coordinates(load_plant("manual"), load_plant("manual")))
    for section in (moved.params, moved.drive, moved.surface):
        for field in dataclasses.fields(section):
            value = getattr(section, field.name)
            assert not isinstance(value, np.generic), (field.name, type(value))


@pytest.mark.slow
def test_a_parameter_the_runs_cannot_pin_is_named_and_the_file_still_written(moved_identification, tmp_path):
    # The coast-down alone never brakes: the brake's parameters have no residual to move. Fitted
    # with two it does pin (the road's static friction) or pins loosely: the same rule as a whole
    # fit's, in 7 s of wall time rather than 96 s (AMD EPYC VM, 2026-12-24).
    out, report = tmp_path / "params.yaml", tmp_path / "fit.json"
    result = run_cli("rig-sim", "fit", str(moved_identification / "coast_down"),
                     str(moved_identification / "validation"), "--from", "manual", "--only",
                     "brake_gain_nm,brake_offset_nm,brake_lag_per_s,wheel_viscous_nms,road_static_nm",
                     "--out", str(out), "--json", str(report), timeout=900)
    assert result.returncode == 0, result.stdout + result.stderr
    said = json.loads(report.read_text())
    named = next(w for w in said["warnings"] if "not pinned by these runs" in w)
    for name in ("brake_gain_nm", "brake_offset_nm", "brake_lag_per_s"):
        assert name in named and name in result.stderr
    assert "road_static_nm" not in named  # the coast-down pins it
    assert "not pinned by these runs" in out.read_text()  # said in the file's header too
    assert said["written"] and load_plant(str(out)).params.brake_gain_nm == load_plant("manual").params.brake_gain_nm
    # Each start's values, as the result's: where the starts ended can be read back
    best = min(said["starts"], key=lambda s: s["rms_counts"])
    assert {n: v for n, v in best["values"].items()} == {n: p["fitted"] for n, p in said["parameters"].items()}


@pytest.mark.slow
def test_a_residual_above_the_counts_noise_floor_is_said_in_the_output_and_the_file(tmp_path):
    # A rig the model does not quite describe: its brake acts 4 ms late, a dead time rig-sim fit
    # does not model.
    out_id = tmp_path / "id"
    ident = run_cli("abs-hil", "identify", "--config", str(hil_config(tmp_path)), "--clock", "lockstep", "--rerun",
                    "off", "--quiet", "--experiments", "brake_prbs,validation", "--set", "emulator.rig.dead_time_ms=4",
                    "--out", str(out_id), timeout=600)
    assert ident.returncode == 0, ident.stderr[-2000:]
    out, report = tmp_path / "params.yaml", tmp_path / "fit.json"
    result = run_cli("rig-sim", "fit", str(out_id), "--only", "brake_lag_per_s", "--out", str(out), "--json",
                     str(report), timeout=900)
    assert result.returncode == 0, result.stdout + result.stderr
    said = json.loads(report.read_text())
    # Measured: 0.6 counts, about 2 times the floor of 0.28 (the maker plant without the dead time: 1.0 times)
    assert said["above_floor"] > 1.5 and "times the" in result.stderr and "counts' noise allows" in result.stderr
    assert "# warning: RMS residual" in out.read_text()
