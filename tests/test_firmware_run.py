"""The default experiment with each firmware core in rig-sim: `abs-hil run --set
emulator.firmware=c` and `=python` both end STOPPED, lockstep, with the same truth.csv and
the same frames byte for byte; and the key reaches the in-process experiment too."""

import json

from abs_hil.config import FIRMWARES

from helpers import hil_config, run_cli


def _frames(can_log):
    """can.log without its wall-clock stamps."""
    return [line.split(" ", 1)[1] for line in can_log.read_text().splitlines()]


def test_both_firmwares_stop_the_default_run_with_the_same_truth_and_frames(tmp_path):
    runs = {}
    for firmware in FIRMWARES:
        out = tmp_path / firmware
        result = run_cli("abs-hil", "run", "--config", str(hil_config(tmp_path / f"cfg-{firmware}")), "--clock",
                         "lockstep", "--rerun", "off", "--quiet", "--set", f"emulator.firmware={firmware}", "--out",
                         str(out), timeout=300)
        assert result.returncode == 0, result.stderr[-2000:]
        assert json.loads((out / "summary.json").read_text())["result"] == "STOPPED"
        assert json.loads((out / "emulator.json").read_text())["firmware"] == firmware
        runs[firmware] = out
    c, python = runs["c"], runs["python"]
    assert (c / "truth.csv").read_bytes() == (python / "truth.csv").read_bytes()
    assert _frames(c / "can.log") == _frames(python / "can.log")


def test_the_firmware_key_reaches_the_in_process_experiment(tmp_path):
    out = tmp_path / "exp"
    result = run_cli("abs-hil", "simulate", "--experiment", "--rerun", "off", "--set", "emulator.firmware=python",
                     "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert json.loads((out / "emulator.json").read_text())["firmware"] == "python"
    refused = run_cli("abs-hil", "run", "--clock", "lockstep", "--set", "emulator.firmware=rust")
    assert refused.returncode == 2 and "firmware" in refused.stderr and "'c'" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1
