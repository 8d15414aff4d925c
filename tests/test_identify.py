"""`abs-hil identify` as a user runs it: the plan first, one run folder per experiment,
within the firmware's state machine, each ended STOPPED through the same loop and gate."""

import json
import math

import pytest

from abs_hil.safety.programs import PROGRAMS
from firmware_protocol.contract import OVERSPEED_TRIP_RPM
from firmware_protocol.identification import EXPERIMENTS

from helpers import run_cli, shared_identification, yaml_config

# The budget for the whole identification, in rig time.
IDENTIFICATION_BUDGET_S = 300.0
OVERSPEED_TRIP_RADPS = OVERSPEED_TRIP_RPM * 2 * math.pi / 60


@pytest.fixture(scope="module")
def identification():
    """Every experiment against the emulator's default (maker) plant, in lockstep: the suite's
    one such identification (the docs' quickstart fits it too)."""
    return shared_identification("maker")


@pytest.mark.slow
def test_identify_prints_its_plan_before_the_first_experiment_and_ends_every_one_stopped(identification):
    result, out = identification
    assert result.returncode == 0, result.stderr[-2000:]
    lines = result.stdout.splitlines()
    plan = next(i for i, line in enumerate(lines) if line.startswith("identification plan"))
    first_run = next(i for i, line in enumerate(lines) if line.startswith(EXPERIMENTS[0] + " ") and "STOPPED" in line)
    assert plan < first_run
    assert all(any(line.strip().startswith(name) for line in lines[plan:first_run]) for name in EXPERIMENTS)
    record = json.loads((out / "identify.json").read_text())
    assert [r["experiment"] for r in record["runs"]] == list(EXPERIMENTS) and record["not_run"] == []
    for run in record["runs"]:
        folder = out / run["folder"]
        assert run["result"] == "STOPPED" and run["exit"] == 0
        for name in ("config.yaml", "trace.csv", "can.log", "summary.json", "truth.csv"):
            assert (folder / name).is_file(), folder / name


@pytest.mark.slow
def test_each_experiment_takes_about_what_its_plan_says_and_all_of_them_under_five_minutes(identification):
    _, out = identification
    record = json.loads((out / "identify.json").read_text())
    for run in record["runs"]:
        # The plan's figures were measured on this plant (lockstep: the same every time); 10 %
        # either way leaves room for a change of the programs to be noticed, not hidden.
        expected = PROGRAMS[run["experiment"]].expected_s
        assert 0.9 * expected <= run["rig_time_s"] <= 1.1 * expected, run
        assert run["rig_time_s"] < PROGRAMS[run["experiment"]].time_limit_s
    assert record["rig_time_s"] < IDENTIFICATION_BUDGET_S


@pytest.mark.slow
def test_the_programs_drive_only_while_spinning_up_and_brake_only_while_braking(identification):
    from abs_hil.records.trace import read_csv
    _, out = identification
    for name in EXPERIMENTS:
        truth = read_csv(out / name / "truth.csv")  # what the emulated firmware applied, in its states
        driven, braked = truth["drive_duty"] > 0, truth["brake_duty"] > 0
        assert set(truth["state"][driven]) <= {"SPIN_UP"}, name
        assert set(truth["state"][braked]) <= {"BRAKING", "FULL_BRAKE"}, name
        assert truth["road_omega_radps"].max() < OVERSPEED_TRIP_RADPS, name  # never near the rig's trip


@pytest.mark.slow
def test_an_identification_run_replays_to_the_same_commands(identification):
    _, out = identification
    result = run_cli("abs-hil", "replay", str(out / "brake_ramps"))
    assert result.returncode == 0, result.stdout + result.stderr


def test_an_unknown_experiment_is_refused_in_one_line_before_anything_starts(tmp_path):
    out = tmp_path / "id"
    result = run_cli("abs-hil", "identify", "--experiments", "coast_down,spin_down", "--out", str(out))
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "spin_down unknown" in result.stderr
    assert "coast_down" in result.stderr and not out.exists()


def test_identify_on_a_real_rig_bus_needs_arm_and_sends_nothing_without_it(tmp_path):
    cfg = yaml_config(tmp_path, bus__interface="socketcan", bus__channel="can0", emulator__start=False)
    out = tmp_path / "id"
    result = run_cli("abs-hil", "identify", "--config", str(cfg), "--out", str(out))
    assert result.returncode == 2, result.stderr
    assert "--arm" in result.stderr and "identification plan" not in result.stdout and not out.exists()
