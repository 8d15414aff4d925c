"""`rig-sim fit` as a user runs it: the refusals (one line, exit 2, nothing written), the
rules it fits by (residuals from the bus alone), and the recovery of a plant it does not
know from `abs-hil identify`'s runs against the emulator."""

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from rig_sim.bus_record import BadRunFolder, read_bus_record
from rig_sim.fit import FITTED, Residuals, plant_with, values
from rig_sim.plant import load_plant
from tests.helpers import ROOT, hil_config, run_cli, yaml_config

pytestmark = pytest.mark.slow
MOVED_RIG = ROOT / "tests" / "data" / "moved_rig.yaml"


@pytest.fixture(scope="module")
def moved_identification(tmp_path_factory):
    """abs-hil identify in lockstep against the emulator running a plant the fit does not know."""
    tmp = tmp_path_factory.mktemp("moved")
    emulator = yaml_config(tmp, "configs/emulator.yaml", "emulator.yaml", rig__params=str(MOVED_RIG))
    out = tmp / "id"
    result = run_cli("abs-hil", "identify", "--config", str(hil_config(tmp)), "--set", f"emulator.config={emulator}",
                     "--clock", "lockstep", "--rerun", "off", "--quiet", "--out", str(out), timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    return out


def test_the_model_replays_a_run_to_within_its_counts_quantisation_on_the_plant_that_made_it(moved_identification):
    # The emulator's own firmware and physics, fed the run's commands at the times they were
    # answered: at the true parameters every count is the model's angle rounded down.
    rec = read_bus_record(moved_identification / "brake_ramps")
    from rig_sim.fit import simulate
    wheel, road = simulate(load_plant(str(MOVED_RIG)), rec)
    for model, counts in ((wheel, rec.wheel_counts), (road, rec.road_counts)):
        offset = model - counts
        assert offset.min() >= -1e-6 and offset.max() < 1.0 + 1e-6


def test_the_residuals_are_at_the_noise_floor_at_the_truth_and_far_above_it_elsewhere(moved_identification):
    records = [read_bus_record(moved_identification / n) for n in ("coast_down", "brake_steps")]
    manual = load_plant("manual")
    fun = Residuals(manual, records)
    truth = values(load_plant(str(MOVED_RIG))) / values(manual)
    rms_truth = float(np.sqrt(np.mean(fun(truth) ** 2)))
    rms_manual = float(np.sqrt(np.mean(fun(np.ones(len(FITTED))) ** 2)))
    # Measured: 2.3 counts at the truth (the window starts' speeds from counts), hundreds at manual.
    assert rms_truth < 4.0 and rms_manual > 50 * rms_truth


def test_the_fit_never_opens_the_emulators_truth(moved_identification, tmp_path):
    run = tmp_path / "brake_steps"
    shutil.copytree(moved_identification / "brake_steps", run)
    (run / "truth.csv").write_text("not a truth file\n")
    (run / "truth.csv").chmod(0)
    assert read_bus_record(run).commands  # what it reads is can.log and config.yaml alone


def test_a_folder_that_is_not_an_identification_run_is_refused_in_one_line(moved_identification, tmp_path):
    abs_run = tmp_path / "abs"
    shutil.copytree(moved_identification / "spin_up", abs_run)
    cfg = abs_run / "config.yaml"
    cfg.write_text(cfg.read_text().replace("program: spin_up", "program: abs"))
    out = tmp_path / "params.yaml"
    result = run_cli("rig-sim", "fit", str(abs_run), str(moved_identification / "validation"), "--out", str(out))
    assert result.returncode == 2 and not out.exists()
    assert result.stderr.count("\n") == 1 and "not an identification experiment" in result.stderr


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


def test_a_fit_without_a_held_out_run_or_onto_an_existing_file_is_refused(moved_identification, tmp_path):
    out = tmp_path / "params.yaml"
    result = run_cli("rig-sim", "fit", str(moved_identification / "spin_up"), "--out", str(out))
    assert result.returncode == 2 and "held-out validation run" in result.stderr and not out.exists()
    out.write_text("kept\n")
    result = run_cli("rig-sim", "fit", str(moved_identification), "--out", str(out))
    assert result.returncode == 2 and "--force" in result.stderr and out.read_text() == "kept\n"


BRAKE = ("brake_gain_nm", "brake_offset_nm", "brake_jump_nm", "brake_lag_per_s")


def brake_unknown(tmp_path: Path) -> Path:
    """The recovery plant with its brake map and lag back at the manual set's: what the fit is to find."""
    import yaml
    data = yaml.safe_load(MOVED_RIG.read_text())
    data["rig"] = {k: v for k, v in data["rig"].items() if not k.startswith("brake_")}
    path = tmp_path / "brake_unknown.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_fit_recovers_a_brake_map_it_does_not_know_within_two_percent(moved_identification, tmp_path):
    # The smaller budget of the recovery figure (make bench-identify has the whole one): the
    # brake's four parameters, moved 12-20 % (the jump x 4.9), from the three braking runs.
    out = tmp_path / "params.yaml"
    result = run_cli("rig-sim", "fit", *(str(moved_identification / n) for n in
                                         ("brake_steps", "brake_ramps", "brake_prbs", "validation")),
                     "--from", str(brake_unknown(tmp_path)), "--only", ",".join(BRAKE), "--out", str(out),
                     timeout=900)
    assert result.returncode == 0, result.stdout + result.stderr
    fitted, truth = load_plant(str(out)), load_plant(str(MOVED_RIG))
    for p, f, t in zip(FITTED, values(fitted), values(truth), strict=True):
        # Measured: gain +0.05 %, offset +0.07 %, jump -1.4 %, lag -0.8 %; the rest as given.
        assert abs(f / t - 1) < (0.02 if p.name in BRAKE else 1e-9), (p.name, f, t)
    assert abs(fitted.params.brake_dead_zone_duty / truth.params.brake_dead_zone_duty - 1) < 0.005
    wheel, road = (float(x) for x in re.search(r"wheel speed ([\d.]+) %, road speed ([\d.]+) %",
                                               result.stdout).groups())
    assert wheel >= 98.0 and road >= 98.0  # measured 99.94 and 99.93


def test_a_fit_that_does_not_converge_says_so_and_writes_nothing(moved_identification, tmp_path):
    out = tmp_path / "params.yaml"
    result = run_cli("rig-sim", "fit", str(moved_identification / "brake_prbs"),
                     str(moved_identification / "validation"), "--from", str(brake_unknown(tmp_path)),
                     "--only", "brake_lag_per_s", "--max-iterations", "1", "--out", str(out), timeout=600)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "did not converge" in result.stderr and not out.exists()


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
    moved = plant_with(manual, np.full(len(FITTED), 1.1))
    assert np.allclose(values(moved) / values(manual), 1.1)
    for fixed in ("wheel_radius_m", "road_radius_m", "road_inertia_kgm2", "gravity_moment_nm", "lever_angle_deg"):
        assert getattr(moved.params, fixed) == getattr(manual.params, fixed)
    assert moved.surface.c2 == manual.surface.c2
    assert json.dumps([p.name for p in FITTED])  # a fixed, named list (docs/model.md)
