"""A HIL config's `emulator:` takes the emulator config's own keys (rig, thresholds, faults)
beside the launch keys, in every command that starts an emulator, as campaigns do:
`--set emulator.rig.params=FILE` first, then the HIL config's keys, then the file
`emulator.config` names, then rig-sim's defaults. The bus is the HIL config's alone."""

import dataclasses
import json

import pytest
import yaml

from abs_hil.config import EMULATOR_SCALARS, EMULATOR_SECTIONS, FIRMWARES, EmulatorLaunch, load
from firmware_protocol.yamlconfig import ConfigError
from rig_sim.config import EmulatorConfig
from sil_harness.emulator_config import emulator_config

from helpers import ROOT, hil_config, run_cli, yaml_config

MOVED_RIG = ROOT / "tests" / "data" / "moved_rig.yaml"


def test_the_hil_configs_emulator_sections_are_the_emulators_own():
    # abs_hil does not import rig_sim, so its list of rig-sim's sections is held to rig-sim's here.
    own = {f.name for f in dataclasses.fields(EmulatorConfig)} - {"bus", *EMULATOR_SCALARS}
    assert set(EMULATOR_SECTIONS) == own
    assert {"clock", "firmware"} <= {f.name for f in dataclasses.fields(EmulatorConfig)}
    # one default for the firmware core on both sides
    assert EmulatorLaunch().firmware == EmulatorConfig().firmware and set(FIRMWARES) == {"c", "python"}


def _files(tmp_path, hil_changes=None, emulator_changes=None):
    emulator = yaml_config(tmp_path, "configs/emulator.yaml", "emulator.yaml", **(emulator_changes or {}))
    return hil_config(tmp_path, emulator__config=str(emulator), **(hil_changes or {}))


def test_set_wins_over_the_hil_config_which_wins_over_the_emulators_file(tmp_path):
    cfg = _files(tmp_path, {"emulator__rig__road_change_after_m": 5.0},
                 {"rig__road_after": "compact_snow", "rig__road_change_after_m": 4.0, "faults__drop_rx": 0.01})
    hil = load(str(cfg))
    emu = emulator_config(hil, "test")
    assert (emu.rig.road_after, emu.rig.road_change_after_m, emu.faults.drop_rx) == ("compact_snow", 5.0, 0.01)
    emu = emulator_config(load(str(cfg), [("emulator.rig.road_change_after_m", 6.0)]), "test")
    assert emu.rig.road_change_after_m == 6.0 and emu.rig.road_after == "compact_snow"
    assert emulator_config(load(None), "test") == EmulatorConfig()  # nothing named: rig-sim's defaults


def test_the_clock_is_the_runs_and_the_emulators_file_gives_it_only_where_the_hil_config_does_not(tmp_path):
    lockstep_file = _files(tmp_path, emulator_changes={"clock": "lockstep"})
    data = yaml.safe_load(lockstep_file.read_text())
    del data["emulator"]["clock"]  # configs/hil.yaml says realtime
    lockstep_file.write_text(yaml.safe_dump(data))
    assert load(str(lockstep_file)).emulator.clock == "lockstep"
    both = _files(tmp_path, {"emulator__clock": "realtime"}, {"clock": "lockstep"})
    assert load(str(both)).emulator.clock == "realtime"
    assert load(str(both), [("emulator.clock", "lockstep")]).emulator.clock == "lockstep"


def test_the_emulators_bus_is_refused_saying_why(tmp_path):
    with pytest.raises(ConfigError, match=r"emulator\.bus: the emulator joins the run's own bus"):
        load(None, [("emulator.bus.port", 4)])
    result = run_cli("abs-hil", "run", "--set", "emulator.bus.channel=vcan0", "--out", str(tmp_path / "out"))
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "bus.port" in result.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", [("run",), ("identify",), ("bench", "--runs", "1"), ("soak", "--minutes", "0.1")])
def test_a_bad_emulator_key_is_one_line_exit_2_before_anything_starts(tmp_path, command):
    out = tmp_path / "out"
    result = run_cli("abs-hil", *command, "--config", str(hil_config(tmp_path)), "--set",
                     "emulator.rig.params=nope", "--out", str(out))
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "emulator.rig: params='nope' unknown, allowed: manual, maker" \
        in result.stderr
    assert not out.exists()


def _ran_on(run_dir) -> str:
    return json.loads((run_dir / "emulator.json").read_text())["params"]


def test_set_emulator_rig_params_reaches_the_emulator_of_run_and_identify(tmp_path):
    cfg = str(hil_config(tmp_path))
    run = tmp_path / "run"
    # With the recording on: the emulator's live truth reads the wheel's radius from the file
    result = run_cli("abs-hil", "run", "--config", cfg, "--clock", "lockstep", "--quiet",
                     "--set", f"emulator.rig.params={MOVED_RIG}", "--out", str(run))
    assert result.returncode == 0, result.stderr
    assert _ran_on(run) == str(MOVED_RIG) and (run / "run.rrd").exists()
    assert yaml.safe_load((run / "config.yaml").read_text())["emulator"]["rig"]["params"] == str(MOVED_RIG)
    ident = tmp_path / "id"
    result = run_cli("abs-hil", "identify", "--config", cfg, "--clock", "lockstep", "--rerun", "off", "--quiet",
                     "--experiments", "spin_up", "--set", f"emulator.rig.params={MOVED_RIG}", "--out", str(ident))
    assert result.returncode == 0, result.stderr
    assert _ran_on(ident / "spin_up") == str(MOVED_RIG)


def test_set_emulator_rig_params_reaches_the_in_process_experiment(tmp_path):
    out = tmp_path / "exp"
    result = run_cli("abs-hil", "simulate", "--experiment", "--rerun", "off", "--set", "emulator.rig.params=manual",
                     "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert _ran_on(out) == "manual"
