"""One arm gate that no command can miss: a config that can reach a real rig runs only with
--arm, in realtime, within the rig's limits; every command that runs the loop goes through
it before it starts anything, and the loop checks it again where it opens the bus."""

import dataclasses
import time

import pytest

from abs_hil.config import HilConfig, load
from abs_hil.runtime import hil
from abs_hil.safety.arming import ArmRefused, Clearance, arming_reason, clear, overspeed_trip_kmh
from firmware_protocol.bus import BusConfig, hardware_reach
from firmware_protocol.contract import RIG_DUTY_CLAMP

from helpers import ROOT, record_fault, run_cli, skip_unless_interface_absent, yaml_config

RIG = str(ROOT / "configs/rig.yaml")


def test_only_host_local_buses_and_vcan_devices_cannot_reach_a_rig(tmp_path):
    assert hardware_reach(BusConfig()) is None                                    # udp_multicast, hop_limit 0
    assert hardware_reach(BusConfig(interface="virtual", channel="x")) is None
    assert hardware_reach(BusConfig(interface="abs_hil_inline", channel="x")) is None
    assert hardware_reach(BusConfig(interface="socketcan", channel="vcan0"), sysfs=tmp_path) is None
    assert "can0 can reach a CAN adapter" in hardware_reach(BusConfig(interface="socketcan", channel="can0"))
    assert hardware_reach(BusConfig(interface="pcan", channel="PCAN_USBBUS1")) is not None
    assert hardware_reach(BusConfig(interface="kvaser", channel="0")) is not None
    (tmp_path / "vcan9" / "device").mkdir(parents=True)  # an adapter that was renamed vcan9
    assert "physical adapter" in hardware_reach(BusConfig(interface="socketcan", channel="vcan9"), sysfs=tmp_path)


def test_a_bus_that_reaches_hardware_needs_arming_whatever_require_arm_says():
    cfg = HilConfig(bus=BusConfig(interface="socketcan", channel="can0"))
    assert not cfg.safety.require_arm and arming_reason(cfg) is not None
    with pytest.raises(ArmRefused, match="drives a real rig"):
        clear(cfg, False, "x.yaml")
    assert arming_reason(HilConfig()) is None
    asked = dataclasses.replace(HilConfig(), safety=dataclasses.replace(HilConfig().safety, require_arm=True))
    assert arming_reason(asked) == "safety.require_arm is true"


def test_an_armed_config_must_keep_within_the_rigs_clamp_and_below_its_trip():
    cfg = dataclasses.replace(load(RIG), emulator=dataclasses.replace(load(RIG).emulator, clock="realtime"))
    assert clear(cfg, True, "rig.yaml").armed
    over = dataclasses.replace(cfg, controller=dataclasses.replace(
        cfg.controller, brake=dataclasses.replace(cfg.controller.brake, duty_clamp=RIG_DUTY_CLAMP + 0.01)))
    with pytest.raises(ArmRefused, match="duty_clamp=0.71 is above the rig's brake driver limit, allowed: at most 0.7"):
        clear(over, True, "rig.yaml")
    at_trip = dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment,
                                                                      overspeed_kmh=overspeed_trip_kmh(cfg)))
    with pytest.raises(ArmRefused, match="at or above the rig's 2344 rpm overspeed trip"):
        clear(at_trip, True, "rig.yaml")
    lockstep = dataclasses.replace(cfg, emulator=dataclasses.replace(cfg.emulator, clock="lockstep"))
    with pytest.raises(ArmRefused, match="--clock lockstep is refused, allowed: realtime"):
        clear(lockstep, True, "rig.yaml")
    # The same limits do not bind a config that cannot reach a rig (the emulator's clamp is 1.0).
    assert not clear(dataclasses.replace(over, bus=BusConfig(), safety=HilConfig().safety), False, "x").armed


def test_the_loop_takes_only_the_gates_clearance_and_checks_it_where_it_opens_the_bus(tmp_path):
    with pytest.raises(TypeError, match="arm gate's Clearance"):
        hil.run(HilConfig(), tmp_path / "run")
    with pytest.raises(TypeError, match="comes from abs_hil.safety.arming.clear"):
        Clearance(load(RIG), True)
    assert not (tmp_path / "run").exists()
    # A clearance whose config was swapped after the gate (object.__setattr__ on the frozen
    # dataclass) is refused where the bus is opened, before anything is written.
    cleared = clear(HilConfig(), False, "built-in")
    object.__setattr__(cleared, "config", load(RIG))
    with pytest.raises(ArmRefused, match="was not armed; nothing was sent"):
        hil.run(cleared, tmp_path / "run")
    assert not (tmp_path / "run").exists()


COMMANDS = {"run": ("run",), "soak": ("soak", "--minutes", "0.05")}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_command_refuses_a_real_rig_config_unarmed_before_it_starts_anything(tmp_path, command):
    out = tmp_path / "out"
    start = time.monotonic()
    result = run_cli("abs-hil", *COMMANDS[command], "--config", RIG, "--out", str(out))
    took_s = time.monotonic() - start
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [f"abs-hil {command}: {RIG} drives a real rig (socketcan can0 can reach a "
                                          "CAN adapter); nothing was sent. Check the rig, then run again with --arm"]
    assert not out.exists()  # no run folder, no soak sampler, no emulator, no logger
    record_fault("rig", f"abs-hil {command} with configs/rig.yaml, no --arm", "nothing started or sent, exit 2",
                 f"exit 2 after {took_s:.2f} s, one line, no folder", order=list(COMMANDS).index(command))


@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_config_edited_onto_a_hardware_bus_needs_arm_though_it_does_not_ask(tmp_path, command):
    cfg = yaml_config(tmp_path, bus__interface="pcan", bus__channel="PCAN_USBBUS1")  # require_arm: false
    result = run_cli("abs-hil", *COMMANDS[command], "--config", str(cfg), "--out", str(tmp_path / "out"))
    assert result.returncode == 2
    assert "drives a real rig (pcan PCAN_USBBUS1 can reach a CAN adapter); nothing was sent" in result.stderr
    assert not (tmp_path / "out").exists()


def test_an_armed_real_rig_config_is_refused_in_lockstep_and_beyond_the_rigs_clamp(tmp_path):
    skip_unless_interface_absent("can0")  # before anything with --arm starts
    out = tmp_path / "out"
    lockstep = run_cli("abs-hil", "run", "--config", RIG, "--arm", "--clock", "lockstep", "--out", str(out))
    assert lockstep.returncode == 2 and "--clock lockstep is refused, allowed: realtime" in lockstep.stderr
    soak = run_cli("abs-hil", "soak", "--minutes", "0.05", "--config", RIG, "--arm", "--clock", "lockstep",
                   "--out", str(out))
    assert soak.returncode == 2 and "--clock lockstep is refused" in soak.stderr
    hot = yaml_config(tmp_path, "configs/rig.yaml", controller__brake__duty_clamp=0.8)
    clamp = run_cli("abs-hil", "run", "--config", str(hot), "--arm", "--out", str(out))
    assert clamp.returncode == 2 and "duty_clamp=0.8 is above the rig's brake driver limit" in clamp.stderr
    assert not out.exists()
    record_fault("rig", "configs/rig.yaml --arm in lockstep, or with a clamp above 0.7",
                 "refused, nothing sent, exit 2",
                 "exit 2, one line naming what is allowed; no folder")
