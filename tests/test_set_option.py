"""`--set KEY=VALUE`: one key of a command's own config on the command line, checked as the
file is, winning over it, and what the run folder's config.yaml and the arm gate see."""

import json

import pytest
import yaml

from abs_hil.records.trace import read_csv
from firmware_protocol.yamlconfig import ConfigError, parse_set
from sil_harness.campaign_spec import load_campaign

from helpers import ROOT, hil_config, run_cli, yaml_config


def test_a_set_key_wins_over_the_file_and_is_what_the_run_folder_holds(tmp_path):
    cfg = hil_config(tmp_path)
    out = tmp_path / "run"
    result = run_cli("abs-hil", "run", "--config", str(cfg), "--clock", "lockstep", "--quiet", "--rerun", "off",
                     "--set", "experiment.slip_ref_stepped=0.15", "--set", "controller.kd_nms=0.3",
                     "--out", str(out))
    assert result.returncode == 0, result.stderr
    held = yaml.safe_load((out / "config.yaml").read_text())
    assert held["experiment"]["slip_ref_stepped"] == 0.15 and held["controller"]["kd_nms"] == 0.3
    summary = json.loads((out / "summary.json").read_text())
    assert [seg["slip_ref"] for seg in summary["segments"]] == pytest.approx([0.1, 0.15])  # it braked to it


@pytest.mark.parametrize("command", [("run",), ("bench", "--runs", "1"), ("soak", "--minutes", "0.1")])
@pytest.mark.parametrize("setting, said", [
    ("experiment.nope=1", "experiment.nope: unknown key, allowed: descents, drive_duty,"),
    ("experiment.slip_ref=abc", "experiment.slip_ref: expected a number, got str 'abc'"),
    ("experiment.slip_ref=[0.1, 0.2]", "experiment.slip_ref: expected a number, got list"),
    ("safety.max_missed_replies=0", "max_missed_replies"),
])
def test_an_unknown_key_or_bad_value_is_one_line_exit_2_before_anything_starts(tmp_path, command, setting, said):
    out = tmp_path / "out"
    result = run_cli("abs-hil", *command, "--config", str(hil_config(tmp_path)), "--set", setting, "--out", str(out))
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "with --set" in result.stderr and said in result.stderr
    assert not out.exists()


def test_the_arm_gate_judges_the_config_with_its_sets():
    # Without --arm nothing is opened, so the rig's interface need not be absent here.
    result = run_cli("abs-hil", "run", "--set", "bus.interface=socketcan", "--set", "bus.channel=can0")
    assert result.returncode == 2 and "with --set drives a real rig" in result.stderr
    result = run_cli("abs-hil", "run", "--set", "safety.require_arm=true")
    assert result.returncode == 2 and "--arm" in result.stderr


@pytest.mark.parametrize("text, said", [
    ("experiment.slip_ref", "expected KEY=VALUE"),
    ("=1", "expected KEY=VALUE"),
    ("experiment..slip_ref=1", "expected KEY=VALUE"),
    ("experiment={slip_ref: 1}", "VALUE must be a YAML scalar or flow list, not a dict"),
    ("experiment.slip_ref=[1, [2]]", "VALUE must be a YAML scalar or flow list"),
])
def test_a_malformed_set_is_refused_naming_it(text, said):
    with pytest.raises(ValueError, match=said):
        parse_set(text)
    result = run_cli("abs-hil", "run", "--set", text)
    assert result.returncode == 2 and said in result.stderr.splitlines()[-1]


def test_values_are_yaml_scalars_and_flow_lists():
    assert parse_set("a.b=0.25") == ("a.b", 0.25)
    assert parse_set("a.b=true") == ("a.b", True)
    assert parse_set("a.b=null") == ("a.b", None)
    assert parse_set("a.b=nffc+pd") == ("a.b", "nffc+pd")
    assert parse_set("a.b=[0.03, 0.03, 0.03]") == ("a.b", [0.03, 0.03, 0.03])
    assert parse_set("a.b=x=y") == ("a.b", "x=y")


def test_simulate_sets_keys_of_its_sil_config_which_has_no_experiment(tmp_path):
    out = tmp_path / "sim"
    result = run_cli("abs-hil", "simulate", "--no-figures", "--rerun", "off", "--set", "scenario.initial_speed_mps=12",
                     "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert read_csv(out / "trace.csv")["road_speed_true_mps"][0] == pytest.approx(12.0, abs=0.05)  # one step in
    result = run_cli("abs-hil", "simulate", "--set", "experiment.slip_ref=0.1")
    assert result.returncode == 2 and "experiment: unknown key, allowed: controller," in result.stderr


def test_rig_sim_sets_keys_of_the_emulator_config():
    result = run_cli("rig-sim", "--set", "faults.drop_rx=2", "--duration", "0.1")
    assert result.returncode == 2 and "drop_rx=2 is out of range, allowed [0, 1]" in result.stderr
    result = run_cli("rig-sim", "--set", "rig.params=nope", "--duration", "0.1")
    assert result.returncode == 2 and "rig: params='nope' unknown, allowed: manual, maker" in result.stderr


CAMPAIGN = """name: sets
kind: {kind}
base: {base}
grid:
  {axis}: [40.0, 60.0]
"""


def test_a_campaigns_set_changes_its_base_and_the_grid_wins_over_it(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(CAMPAIGN.format(kind="sil", base=ROOT / "configs" / "paper_sim.yaml", axis="controller.kp_nm"))
    runs = load_campaign(str(path), sets=[("controller.kd_nms", 0.7), ("controller.kp_nm", 5.0)]).runs
    assert [r.data["controller"]["kp_nm"] for r in runs] == [40.0, 60.0]  # the axis wins
    assert all(r.data["controller"]["kd_nms"] == 0.7 for r in runs)      # the set holds elsewhere
    with pytest.raises(ConfigError, match="controller.kd_gain: unknown key"):
        load_campaign(str(path), sets=[("controller.kd_gain", 1.0)])


def test_an_experiment_campaigns_set_uses_the_files_prefixes(tmp_path):
    base = yaml_config(tmp_path)
    path = tmp_path / "c.yaml"
    path.write_text(CAMPAIGN.format(kind="experiment", base=base, axis="hil.controller.kp_nm"))
    runs = load_campaign(str(path), sets=[("hil.experiment.slip_ref", 0.12), ("emulator.rig.params", "manual")]).runs
    assert {r.data["hil"]["experiment"]["slip_ref"] for r in runs} == {0.12}
    assert {r.data["emulator"]["rig"]["params"] for r in runs} == {"manual"}
    with pytest.raises(ConfigError, match="an experiment's keys start with 'hil.'"):
        load_campaign(str(path), sets=[("experiment.slip_ref", 0.12)])
    result = run_cli("abs-hil", "campaign", str(path), "--set", "hil.experiment.nope=1", "--out", str(tmp_path / "o"))
    assert result.returncode == 2 and "experiment.nope: unknown key" in result.stderr
