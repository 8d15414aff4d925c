"""The bus absent or wrong: a clear error within a second that says what to check, exit 4
(1 when the bus is there but nobody answers), and no run folder left half-written."""

import json
import threading
import time

import pytest

from firmware_protocol.bus import BusConfig, open_bus
from firmware_protocol.codec import BRAKE_COMMAND
from firmware_protocol.frames import Request

from helpers import ROOT, free_port, hil_config, record_fault, run_cli, skip_unless_interface_absent


def timed_run(*args):
    start = time.monotonic()
    result = run_cli("abs-hil", "run", *args)
    return result, time.monotonic() - start


@pytest.mark.realtime  # it times itself: in make test's part that runs alone
def test_missing_vcan0_says_how_to_create_it(tmp_path):
    skip_unless_interface_absent("vcan0")
    cfg = ROOT / "configs/vcan0.yaml"
    result, took_s = timed_run("--config", str(cfg), "--rerun", "off", "--out", str(tmp_path / "run"))
    assert result.returncode == 4
    assert "cannot open CAN bus socketcan vcan0" in result.stderr and "ip link add dev vcan0 type vcan" in result.stderr
    assert not (tmp_path / "run").exists()
    record_fault("bus", "no vcan0 (configs/vcan0.yaml)", "clear error within 1 s saying what to check, exit 4",
                 f"exit 4 after {took_s:.2f} s: says how to create vcan0; no run folder", took_s=took_s)
    assert took_s < 1.5  # process start-up included


@pytest.mark.realtime  # it times itself: in make test's part that runs alone
def test_real_rig_config_refuses_to_run_without_its_interface(tmp_path):
    skip_unless_interface_absent("can0")  # --arm, so only where no rig can be on can0
    result, took_s = timed_run("--config", "configs/rig.yaml", "--arm", "--out", str(tmp_path / "run"))
    assert result.returncode == 4
    assert "cannot open CAN bus socketcan can0" in result.stderr and "ip link show can0" in result.stderr
    assert not (tmp_path / "run").exists()
    record_fault("bus", "no can0 (configs/rig.yaml --arm)", "clear error within 1 s saying what to check, exit 4",
                 f"exit 4 after {took_s:.2f} s; nothing sent, no run folder", took_s=took_s)
    assert took_s < 1.5


def test_a_bad_interface_name_lists_the_allowed_ones(tmp_path):
    cfg = hil_config(tmp_path, bus__interface="sockcan")  # the hop_limit 0 bus, misspelt: never opened
    result, took_s = timed_run("--config", str(cfg), "--out", str(tmp_path / "run"))
    assert result.returncode == 2
    assert "interface='sockcan' is not a python-can interface; allowed:" in result.stderr
    assert "socketcan" in result.stderr and "udp_multicast" in result.stderr  # listed; hop_limit stays 0
    record_fault("bus", "bad interface name", "clear error within 1 s naming the allowed ones, exit 2",
                 f"exit 2 after {took_s:.2f} s, the python-can interfaces listed", took_s=took_s)


@pytest.mark.realtime
def test_nobody_answering_is_a_clear_error_within_a_second_of_the_first_command(tmp_path):
    port = free_port()
    cfg = hil_config(tmp_path, port, emulator__start=False)
    heard, done = [], threading.Event()

    def listen():  # a second listener on the bus: what a rig there would have received
        with open_bus(BusConfig(port=port)) as bus:
            while not done.is_set():
                msg = bus.recv(0.05)
                if msg is not None and msg.arbitration_id == BRAKE_COMMAND.frame_id:
                    heard.append(BRAKE_COMMAND.decode(bytes(msg.data)))

    listener = threading.Thread(target=listen)
    listener.start()
    try:
        result, took_s = timed_run("--config", str(cfg), "--quiet", "--rerun", "off", "--out", str(tmp_path / "run"))
    finally:
        done.set()
        listener.join()
    assert result.returncode == 1
    assert "nobody answered within 1000 ms" in result.stderr and "same channel" in result.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["cycles"] <= 1010
    assert len(heard) > 900 and all(c.request is Request.RELEASE and c.brake_duty == 0 for c in heard[-5:])
    assert {c.request for c in heard[:-5]} == {Request.RESET}  # nothing but RESET before: never driven
    record_fault("bus", "nobody answering", "fault within 1 s of the first command saying what to check, "
                 "safe command, exit 1", f"fault after {summary['cycles']} cycles; a second listener on the bus "
                 f"heard RESET, then 5 RELEASE; exit 1 {took_s:.2f} s after start (process start-up included)",
                 took_s=took_s)
