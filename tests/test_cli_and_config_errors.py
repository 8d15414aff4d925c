"""Bad input: one clear line naming what is wrong and what is allowed, exit 2, nothing written."""

import csv

import pytest

from firmware_protocol.yamlconfig import ConfigError
from sil_harness.config import load as load_sil

from helpers import free_port, run_cli


@pytest.fixture
def base_config(root):
    return (root / "configs/paper_sim.yaml").read_text()


@pytest.mark.parametrize("edit, message", [
    (("  kp_nm: 60.0", "  kp_nm: 60.0\n  kp_gain: 3"), "controller.kp_gain: unknown key, allowed:"),
    (("  kp_nm: 60.0", "  kp_nm: fast"), "controller.kp_nm: expected a number"),
    (("  kp_nm: 60.0", "  kp_nm: -1"), "kp_nm=-1 is out of range"),
    (("  abs_min_speed_mps: 3.0", "  abs_min_speed_mps: 30.0"), "abs_min_speed_mps=30 is out of range"),
    (("fidelity: paper", "fidelity: perfect"), "fidelity: 'perfect' is not allowed, allowed: 'paper', 'rig'"),
    (("{road: rough_ice, until_s: 0.25}", "{road: mud, until_s: 0.25}"), "road='mud' unknown"),
    (("  params: manual", "  params: mine"), "params='mine' unknown, allowed: manual, maker"),
    (("  rough_ice: [[0, 0.1]", "  glacier: [[0, 0.1]"), "reference_slip has no table for road 'rough_ice'"),
    (("fidelity: paper", "fidelity: [paper"), "invalid YAML"),
])
def test_a_bad_sil_config_is_one_line_naming_the_file_and_the_key(tmp_path, base_config, edit, message):
    old, new = edit
    assert old in base_config
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(base_config.replace(old, new, 1))
    with pytest.raises(ConfigError) as raised:
        load_sil(str(cfg))
    text = str(raised.value)
    assert "\n" not in text and str(cfg) in text and message in text, text


def test_simulate_with_a_bad_config_exits_2_with_one_line_and_writes_nothing(tmp_path, base_config):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(base_config.replace("  kp_nm: 60.0", "  kp_nm: fast", 1))
    out = tmp_path / "run"
    result = run_cli("abs-hil", "simulate", "--config", str(cfg), "--out", str(out))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(cfg) in lines[0] and "controller.kp_nm: expected a number" in lines[0], lines
    assert not out.exists()


def test_missing_config_file_is_named(tmp_path):
    result = run_cli("abs-hil", "simulate", "--config", str(tmp_path / "nope.yaml"))
    assert result.returncode == 2
    assert "nope.yaml: file not found" in result.stderr


def test_open_loop_writes_one_row_per_millisecond_with_the_documented_columns(tmp_path):
    out = tmp_path / "trace.csv"
    result = run_cli("rig-sim", "open-loop", "--params", "manual", "--omega0", "180",
                     "--brake-duty", "1.0", "--duration", "2.0", "--out", str(out))
    assert result.returncode == 0, result.stderr
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 2001
    assert {"t_s", "wheel_omega_radps", "road_omega_radps", "brake_torque_nm", "slip"} <= set(rows[0])
    assert float(rows[1]["t_s"]) == pytest.approx(0.001)
    assert float(rows[-1]["road_omega_radps"]) < 180.0


def test_open_loop_with_direct_torque(tmp_path):
    out = tmp_path / "trace.csv"
    result = run_cli("rig-sim", "open-loop", "--brake-torque", "3.5", "--duration", "0.1", "--out", str(out))
    assert result.returncode == 0, result.stderr
    rows = list(csv.DictReader(out.open()))
    assert float(rows[-1]["brake_torque_nm"]) == pytest.approx(3.5)


@pytest.mark.parametrize("args, message", [
    (["--brake-duty", "1.5"], "is not a duty, allowed [0, 1]"),
    (["--duration", "-1"], "must be > 0"),
    (["--omega0", "fast"], "is not a number"),
    (["--brake-duty", "0.5", "--brake-torque", "2"], "not allowed with argument"),
])
def test_open_loop_rejects_bad_arguments_without_writing(tmp_path, args, message):
    out = tmp_path / "trace.csv"
    result = run_cli("rig-sim", "open-loop", *args, "--out", str(out))
    assert result.returncode == 2
    assert message in result.stderr
    assert not out.exists()


@pytest.mark.parametrize("args", [["--rerun-recording-id", "abc"], ["--rerun-url", "rerun+http://127.0.0.1:9876/proxy"]])
def test_rig_sim_live_truth_needs_a_run_folder_and_a_recording(args):
    result = run_cli("rig-sim", *args, "--duration", "0.1")
    assert result.returncode == 2
    assert result.stderr.strip() == ("rig-sim: --rerun-recording-id needs --out (truth.rrd goes there), "
                                     "and --rerun-url needs both")


def test_rig_sim_refuses_fifo_for_a_lockstep_emulator():
    result = run_cli("rig-sim", "--clock", "lockstep", "--fifo", "10", "--duration", "0.1")
    assert result.returncode == 2
    assert result.stderr.strip() == ("rig-sim: --fifo 10 needs --clock realtime; a lockstep emulator runs at "
                                     "normal priority")


def test_rig_sim_live_truth_creates_its_run_folder_or_says_why_it_cannot(tmp_path):
    made = run_cli("rig-sim", "--rerun-recording-id", "abc", "--out", str(tmp_path / "new" / "run"),
                   "--port", str(free_port()), "--duration", "0.2")
    assert made.returncode == 0, made.stderr
    assert (tmp_path / "new" / "run" / "truth.rrd").stat().st_size > 0
    (tmp_path / "file").write_text("")
    refused = run_cli("rig-sim", "--rerun-recording-id", "abc", "--out", str(tmp_path / "file" / "run"),
                      "--duration", "0.1")
    assert refused.returncode == 2
    assert refused.stderr.strip() == f"rig-sim: cannot create the --out folder {tmp_path}/file/run: Not a directory"


def test_help_explains_the_commands():
    result = run_cli("abs-hil", "simulate", "--help")
    assert result.returncode == 0 and "--controller" in result.stdout
    result = run_cli("rig-sim", "open-loop", "--help")
    assert result.returncode == 0 and "--brake-torque" in result.stdout


def test_a_librarys_info_messages_stay_off_stderr_and_the_projects_stay_on():
    """numexpr (asammdf brings it in) says "NumExpr defaulting to 2 threads." at INFO on import,
    before a command's one-line error: only the project's own loggers speak at INFO."""
    import subprocess
    import sys
    code = ("import logging\n"
            "from firmware_protocol.diagnostics import show_project_logs\n"
            "show_project_logs()\n"
            "logging.getLogger('numexpr.utils').info('NumExpr defaulting to 2 threads.')\n"
            "logging.getLogger('distributed.scheduler').info('chatter')\n"
            "logging.getLogger('abs_hil.runtime.hil').info('abs-hil: ours')\n"
            "logging.getLogger('rig_sim.emulator').info('rig-sim: ours')\n"
            "logging.getLogger('numexpr.utils').warning('a library warning')\n")
    err = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stderr
    assert err.splitlines() == ["abs-hil: ours", "rig-sim: ours", "a library warning"]


def test_no_help_text_shows_a_doubled_percent_sign():
    """argparse %-formats an argument's help, but a description only when it names %(prog)s:
    there "%%" reaches the user as typed (rig-sim fit's "95 %%" did)."""
    import argparse

    from abs_hil.cli import build_parser as abs_hil_parser
    from rig_sim.cli import build_parser as rig_sim_parser
    texts = {}
    for name, build in (("abs-hil", abs_hil_parser), ("rig-sim", rig_sim_parser)):
        parser = build()
        texts[name] = parser.format_help()
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                texts.update({f"{name} {sub}": p.format_help() for sub, p in action.choices.items()})
    assert len(texts) > 10
    assert [name for name, text in texts.items() if "%%" in text or "%(" in text] == []
