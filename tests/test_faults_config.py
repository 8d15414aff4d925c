"""Bad configuration for `abs-hil run` and `rig-sim`: one line naming the file, the key and
what is allowed, exit 2, and nothing started (no run folder, no process)."""

import time

import pytest

from abs_hil.config import load as load_hil
from firmware_protocol.yamlconfig import ConfigError
from rig_sim.config import load as load_emulator

from helpers import ROOT, free_port, hil_config, record_fault, run_cli, yaml_config

HIL_CASES = [
    ("unknown key", ("  port: ", "  prot: "), "bus.prot: unknown key, allowed:"),
    ("wrong type", ("  kp_nm: 60.0", "  kp_nm: fast"), "controller.kp_nm: expected a number"),
    ("minimum speed above the spin-up threshold", ("min_speed_kmh: 10.8", "min_speed_kmh: 90"),
     "min_speed_kmh=90 must be below spin_up_speed_kmh=70"),
    ("duty clamp above 1", ("duty_clamp: 1.0", "duty_clamp: 1.5"), "duty_clamp=1.5 is out of range"),
    ("invalid YAML", ("bus:\n", "bus: [\n"), "invalid YAML"),
    ("bad interface name", ("interface: udp_multicast ", "interface: sockcan "),  # hop_limit 0 bus misspelt
     "interface='sockcan' is not a python-can interface; allowed: "),
    ("frames allowed off the host", ("  channel: 239.74.163.2", "  channel: 239.74.163.2\n  hop_limit: 1"),
     "hop_limit=1 would let frames leave this host"),
]


def run_bad(tmp_path, tool, text, *args):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text)
    out = tmp_path / "run"
    start = time.monotonic()
    result = run_cli(tool, *args, "--config", str(cfg), "--out", str(out))
    return result, time.monotonic() - start, cfg, out


def check_one_line(result, cfg, message):
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(cfg) in lines[0] and message in lines[0], result.stderr


def _refused(loader, tmp_path, text: str, message: str) -> str:
    """What the loader says of the file, checked to be one line naming the file and the message."""
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text)
    with pytest.raises(ConfigError) as raised:
        loader(str(cfg))
    said = str(raised.value)
    assert "\n" not in said and said.startswith(f"{cfg}: ") and message in said, said
    said = said.split(f"{cfg}: ", 1)[1]  # for the table: what the user reads after the file name
    return said if len(said) <= 110 else said[:110] + "…"


def _hil_text() -> str:
    return (ROOT / "configs/hil.yaml").read_text().replace("port: 43113", f"port: {free_port()}", 1)


@pytest.mark.parametrize("case, edit, message", HIL_CASES, ids=[c[0] for c in HIL_CASES])
def test_a_bad_hil_config_is_refused_in_one_line_naming_the_file_and_key(tmp_path, case, edit, message):
    text = _hil_text()
    old, new = edit
    assert old in text
    said = _refused(load_hil, tmp_path, text.replace(old, new, 1), message)
    record_fault("config", f"abs-hil run: {case}", "one line naming file and key, exit 2, nothing started",
                 f"`{said}`", order=HIL_CASES.index((case, edit, message)))


def test_run_with_a_bad_config_exits_2_in_one_line_and_starts_nothing(tmp_path):
    text = _hil_text().replace("  port: ", "  prot: ", 1)
    result, took_s, cfg, out = run_bad(tmp_path, "abs-hil", text, "run")
    check_one_line(result, cfg, "bus.prot: unknown key, allowed:")
    assert not out.exists()
    record_fault("config", "abs-hil run: any of the above, from the command line",
                 "exit 2, one line, nothing started", f"exit 2 after {took_s:.2f} s", order=len(HIL_CASES) - 0.5)


def test_missing_config_file_is_named(tmp_path):
    result = run_cli("abs-hil", "run", "--config", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "run"))
    assert result.returncode == 2
    assert result.stderr.strip() == f"abs-hil run: {tmp_path / 'nope.yaml'}: file not found"
    assert not (tmp_path / "run").exists()
    record_fault("config", "abs-hil run: missing file", "one line naming the file, exit 2", "exit 2: `file not found`",
                 order=len(HIL_CASES))


EMULATOR_CASES = [
    ("duty clamp above 1", ("duty_clamp: 1.0", "duty_clamp: 1.5"), "duty_clamp=1.5 is out of range"),
    ("minimum speed above the spin-up threshold", ("min_speed_kmh: 10.8", "min_speed_kmh: 80"),
     "min_speed_kmh=80 must be below spin_up_speed_kmh=70"),
    ("unknown fault key", ("  drop_rx: 0.0", "  drop_rxx: 0.0"), "faults.drop_rxx: unknown key"),
]


@pytest.mark.parametrize("case, edit, message", EMULATOR_CASES, ids=[c[0] for c in EMULATOR_CASES])
def test_a_bad_emulator_config_is_refused_in_one_line_naming_the_file_and_key(tmp_path, case, edit, message):
    text = (ROOT / "configs/emulator.yaml").read_text()
    old, new = edit
    assert old in text
    said = _refused(load_emulator, tmp_path, text.replace(old, new, 1), message)
    record_fault("config", f"rig-sim: {case}", "one line naming file and key, exit 2, nothing started",
                 f"`{said}`", order=10 + EMULATOR_CASES.index((case, edit, message)))


def test_rig_sim_with_a_bad_config_exits_2_in_one_line(tmp_path):
    text = (ROOT / "configs/emulator.yaml").read_text().replace("duty_clamp: 1.0", "duty_clamp: 1.5")
    result, took_s, cfg, out = run_bad(tmp_path, "rig-sim", text, "--port", str(free_port()))
    check_one_line(result, cfg, "duty_clamp=1.5 is out of range")
    assert not out.exists()
    record_fault("config", "rig-sim: any of the above, from the command line", "exit 2, one line, nothing started",
                 f"exit 2 after {took_s:.2f} s", order=10 + len(EMULATOR_CASES))


def test_an_out_folder_that_cannot_be_written_is_one_line_exit_2(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")  # a file where the run folder's parent should be
    result = run_cli("abs-hil", "run", "--config", str(hil_config(tmp_path)), "--rerun", "off", "--out",
                     str(blocker / "run"))
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip() == f"abs-hil run: cannot write the run folder {blocker / 'run'}: Not a directory; " \
                                    "check --out"
    record_fault("config", "abs-hil run: --out cannot be written", "one line naming the folder, exit 2, nothing sent",
                 "exit 2: `cannot write the run folder …: Not a directory; check --out`", order=len(HIL_CASES) + 1)


def test_a_bad_emulator_config_named_by_the_hil_config_is_one_line_exit_2(tmp_path):
    emulator_cfg = yaml_config(tmp_path, "configs/emulator.yaml", "emulator.yaml", rig__duty_clamp=1.5)
    text = hil_config(tmp_path / "base", emulator__config=str(emulator_cfg)).read_text()
    result, took_s, cfg, out = run_bad(tmp_path, "abs-hil", text, "run")
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(emulator_cfg) in lines[0] and "duty_clamp=1.5 is out of range" in lines[0], lines
    assert not out.exists()
    record_fault("config", "abs-hil run: a bad emulator.config", "one line naming its file and key, exit 2",
                 f"exit 2 after {took_s:.2f} s", order=len(HIL_CASES) + 2)
