"""Parameter files: a rig of the user's own wherever a published set is named (rig-sim, its
open-loop runs, the SIL's plant), checked like every config, and the encoders' one-count
jitter as a fault of the emulator."""

import numpy as np
import pytest

from firmware_protocol.codec import WHEEL_ENCODERS
from firmware_protocol.yamlconfig import ConfigError
from rig_sim.friction import ROADS, RigCurve
from rig_sim.params import MAKER, MANUAL
from rig_sim.plant import check_params, load_plant

from helpers import lockstep_run, run_cli


def param_file(tmp_path, text: str, name: str = "myrig.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_a_file_keeps_its_bases_values_for_what_it_leaves_out(tmp_path):
    plant = load_plant(param_file(tmp_path, "base: manual\nrig: {wheel_inertia_kgm2: 0.0085}\n"
                                            "drive: {stall_torque_nm: 2.7}\nsurface: {c4: 0.38}\n"))
    assert plant.params.wheel_inertia_kgm2 == 0.0085 and plant.params.name == "myrig"
    assert plant.params.brake_lag_per_s == MANUAL.brake_lag_per_s and plant.params.road_radius_m == MANUAL.road_radius_m
    assert plant.drive.stall_torque_nm == 2.7 and plant.drive.no_load_speed_radps == 260.0
    assert plant.curve("rig") == RigCurve(c4=0.38) and plant.curve("dry_asphalt") is ROADS["dry_asphalt"]
    assert load_plant("maker").params is MAKER  # the names keep working


@pytest.mark.parametrize("text, said", [
    ("rig: {wheel_inertia: 1}\n", "rig.wheel_inertia: unknown key"),
    ("rig: {wheel_inertia_kgm2: -1}\n", "rig.wheel_inertia_kgm2=-1 must be > 0"),
    ("rig: {brake_dead_zone_duty: 1.5}\n", "brake_dead_zone_duty must be below 1"),
    ("rig: {name: x}\n", "rig.name: the file's path names it"),
    ("base: mine\n", "base: 'mine' is not allowed, allowed: 'manual', 'maker'"),
    ("drive: {stall_torque_nm: 0}\n", "drive.stall_torque_nm=0 must be > 0"),
    ("surface: {c9: 1}\n", "surface.c9: unknown key"),
    ("- 1\n", "top level must be a mapping"),
])
def test_a_bad_file_is_one_line_naming_the_file_and_key(tmp_path, text, said):
    path = param_file(tmp_path, text)
    with pytest.raises(ValueError, match="params: ") as raised:
        check_params(path)
    assert said in str(raised.value) and path in str(raised.value) and "\n" not in str(raised.value)
    result = run_cli("rig-sim", "open-loop", "--params", path, "--out", str(tmp_path / "x.csv"))
    assert result.returncode == 2 and said in result.stderr.splitlines()[-1]
    assert not (tmp_path / "x.csv").exists()


def test_a_missing_file_or_an_unknown_name_is_refused():
    with pytest.raises(ConfigError, match="nowhere.yaml: parameter file not found"):
        load_plant("nowhere.yaml")
    with pytest.raises(ValueError, match="allowed: manual, maker or a parameter file"):
        check_params("mine")


def open_loop(tmp_path, params: str, name: str):
    out = tmp_path / f"{name}.csv"
    result = run_cli("rig-sim", "open-loop", "--params", params, "--omega0", "180", "--duration", "0.5",
                     "--out", str(out))
    assert result.returncode == 0, result.stderr
    return out


def test_a_file_equal_to_its_base_runs_as_the_base_and_a_heavier_wheel_slows_slower(tmp_path):
    same = open_loop(tmp_path, param_file(tmp_path, "base: manual\n", "same.yaml"), "same")
    assert same.read_bytes() == open_loop(tmp_path, "manual", "manual").read_bytes()
    heavy = open_loop(tmp_path, param_file(tmp_path, "base: manual\nrig: {wheel_inertia_kgm2: 0.015}\n",
                                           "heavy.yaml"), "heavy")
    import csv
    last = {name: list(csv.DictReader(open(path)))[-1] for name, path in (("manual", same), ("heavy", heavy))}
    # The same brake torque on twice the inertia: the braked wheel loses speed about half as fast.
    assert float(last["heavy"]["wheel_omega_radps"]) > float(last["manual"]["wheel_omega_radps"])


def test_the_sil_plant_takes_a_file(tmp_path):
    out = tmp_path / "sim"
    path = param_file(tmp_path, "base: manual\n")
    result = run_cli("abs-hil", "simulate", "--no-figures", "--rerun", "off", "--set", f"plant.params={path}",
                     "--out", str(out))
    assert result.returncode == 0, result.stderr
    default = run_cli("abs-hil", "simulate", "--no-figures", "--rerun", "off", "--out", str(tmp_path / "d"))
    assert default.returncode == 0, default.stderr
    assert (out / "trace.csv").read_bytes() == (tmp_path / "d" / "trace.csv").read_bytes()  # paper_sim: manual


def counts(frames):
    return [(WHEEL_ENCODERS.decode(d).wheel_count, WHEEL_ENCODERS.decode(d).road_count)
            for i, d in frames if i == WHEEL_ENCODERS.frame_id]


def test_the_emulator_takes_a_file_and_its_drive_motor_spins_the_wheel(tmp_path):
    same = param_file(tmp_path, "base: maker\n", "same.yaml")
    weak = param_file(tmp_path, "base: maker\ndrive: {stall_torque_nm: 1.5}\n", "weak.yaml")
    default, as_file, weaker = (counts(lockstep_run(args)) for args in ((), ("--params", same), ("--params", weak)))
    assert as_file == default
    # Half the stall torque: the road wheel has turned less after the same 1.2 s of full drive.
    assert weaker[1199][1] < default[1199][1]


def test_encoder_jitter_is_at_most_its_counts_seeded_and_repeatable():
    clean = counts(lockstep_run(("--seed", "5")))
    jittered = counts(lockstep_run(("--seed", "5", "--encoder-jitter", "1")))
    again = counts(lockstep_run(("--seed", "5", "--encoder-jitter", "1")))
    assert jittered == again and len(jittered) == len(clean) == 1500
    wrap = 1 << WHEEL_ENCODERS.signal_bits["wheel_count"]
    offsets = np.array([[(j - c + wrap // 2) % wrap - wrap // 2 for j, c in zip(a, b, strict=True)]
                        for a, b in zip(jittered, clean, strict=True)])
    assert set(np.unique(offsets)) <= {-1, 0, 1}
    assert (offsets != 0).mean() > 0.5  # two thirds of uniform draws from {-1, 0, 1} are not 0


def test_compare_puts_a_plant_of_ones_own_beside_the_nominal_scenarios(tmp_path):
    from sil_harness.compare import SCENARIOS, plan, scenarios
    path = param_file(tmp_path, "base: manual\nrig: {wheel_inertia_kgm2: 0.0085}\n")
    names = [s.name for s in scenarios(path)]
    assert names[:len(SCENARIOS)] == [s.name for s in SCENARIOS]
    assert names[len(SCENARIOS):] == ["HIL lockstep, rig curve, plant myrig",
                                      "SIL, the paper's three roads (rig fidelity), plant myrig"]
    runs = plan(params=path)  # every run built and validated, as the campaign engine would
    on_file = [r for r in runs if r.label.endswith("plant myrig")]
    assert len(on_file) == 8 and {r.data.get("emulator", {}).get("rig", {}).get("params")
                                  or r.data["plant"]["params"] for r in on_file} == {path}
    result = run_cli("abs-hil", "compare", "--params", str(tmp_path / "nowhere.yaml"), "--out", str(tmp_path / "c"))
    assert result.returncode == 2 and "nowhere.yaml: parameter file not found" in result.stderr


def test_the_retuning_campaign_runs_every_gain_on_the_plant_it_is_given(tmp_path):
    from sil_harness.campaign_spec import load_campaign
    path = param_file(tmp_path, "base: manual\n")
    campaign = load_campaign("configs/campaigns/retune_on_plant.yaml", sets=[("emulator.rig.params", path)])
    assert len(campaign.runs) == 27
    assert {r.data["emulator"]["rig"]["params"] for r in campaign.runs} == {path}
    assert {r.data["hil"]["expect"]["result"] for r in campaign.runs} == {"STOPPED"}
