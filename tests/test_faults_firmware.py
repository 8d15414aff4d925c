"""The firmware's own guarantees, whatever the controller sends: its duty clamp, its
overspeed trip, and no action on a stale replayed command (the rig-sim process over the bus)."""

import dataclasses
import json

import can

from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS
from firmware_protocol.frames import BrakeCommand, FirmwareState, Request
from rig_sim.config import EmulatorConfig, RigConfig
from rig_sim.firmware import RigFirmware

from helpers import Client, RigSimProcess, record_fault


def braking_firmware(duty_clamp: float) -> RigFirmware:
    fw = RigFirmware(EmulatorConfig(rig=RigConfig(duty_clamp=duty_clamp)))
    fw.on_command(BrakeCommand(Request.SPIN_UP, 0, 0.0, 1.0))
    fw.physics.reset(fw.spin_up_radps + 1.0, fw.spin_up_radps + 1.0)  # at the threshold
    fw.advance_to(0.001)
    assert fw.state is FirmwareState.BRAKING
    return fw


def test_the_firmware_clamps_the_brake_duty_whatever_the_controller_sends():
    fw = braking_firmware(duty_clamp=0.7)
    for k in range(1, 20):
        fw.on_command(BrakeCommand(Request.BRAKE, k, 1.0, 0.0))
        fw.advance_to(0.001 * (k + 1))
    assert fw.actuator.applied_duty <= 0.7
    record_fault("rig", "brake duty 1.0 sent to a firmware clamped at 0.7", "the firmware clamps it too",
                 f"applied duty {fw.actuator.applied_duty:.3f}")


def test_the_firmware_trips_on_overspeed_and_zeroes_both_outputs():
    fw = braking_firmware(duty_clamp=1.0)
    fw.on_command(BrakeCommand(Request.BRAKE, 1, 0.5, 0.0))
    fw.physics.state = dataclasses.replace(fw.physics.state, road_omega_radps=fw.overspeed_radps + 5.0)
    fw.advance_to(0.002)
    assert fw.state is FirmwareState.SAFE and fw.fault_overspeed
    assert fw.applied_drive_duty == 0.0 and fw.actuator.applied_duty == 0.0
    fw.on_command(BrakeCommand(Request.RESET, 2, 0.0, 0.0))
    assert fw.state is FirmwareState.SAFE  # not until the road wheel has stopped
    record_fault("rig", "road wheel above the rig's 2344 rpm trip", "firmware SAFE, drive and brake off, "
                 "RESET refused until the wheel stops", "SAFE within 1 ms; RESET refused while turning")


def test_stale_resets_replayed_mid_spin_up_are_never_acted_on(tmp_path):
    with RigSimProcess("--clock", "lockstep", out=tmp_path) as rig:
        client = Client(rig.port)
        sent = []

        def command(request, drive=0.0):
            data = client.sender.encode(BrakeCommand(request, client.cycle % 4096, 0.0, drive))
            client.bus.send(can.Message(arbitration_id=BRAKE_COMMAND.frame_id, data=data, is_extended_id=False))
            client.cycle += 1
            sent.append(data)
            assert client.wait_reply()

        try:
            for _ in range(5):
                command(Request.RESET)
            for _ in range(296):  # 301 frames: the last counter is 300 mod 15 = 0
                command(Request.SPIN_UP, drive=1.0)
            last = sent[-1][1] & 0x0F
            # The old RESETs whose counters look 0, 1 and 2 ahead: REPEATED, OK and
            # OK_SOME_LOST to a counter check alone.
            replays = [f for f in sent[:5] if ((f[1] & 0x0F) - last) % 15 in (0, 1, 2)]
            assert len(replays) == 3
            for data in replays:
                client.bus.send(can.Message(arbitration_id=BRAKE_COMMAND.frame_id, data=data, is_extended_id=False))
            for _ in range(30):
                command(Request.SPIN_UP, drive=1.0)
        finally:
            client.close()
        assert rig.stop() == 0
    states = [RIG_STATUS.decode(d).state for _, i, d in client.frames if i == RIG_STATUS.frame_id]
    assert states[-1] is FirmwareState.SPIN_UP and FirmwareState.IDLE not in states[1:]
    rx = json.loads((tmp_path / "emulator.json").read_text())["brake_command_rx"]
    assert rx["STALE"] == 3 and rx["OK"] == len(sent)
    record_fault("rig", "old RESETs replayed mid-spin-up, counters 0-2 ahead, valid CRC",
                 "never acted on, counted", f"firmware stayed in SPIN_UP; {rx['STALE']} of 3 counted STALE, "
                 f"all {rx['OK']} genuine commands taken")
