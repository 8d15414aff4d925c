"""The firmware's own guarantees whatever the controller sends, on both firmware cores (the
C one a rig runs and its Python twin): its duty clamp, its overspeed trip, full brake below
the minimum speed, bad frames counted; through the core's own interface (its ticks, clock,
counters and frames), and over the bus against the rig-sim process: no action on a stale
replayed command."""

import json

import can
import pytest

from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS
from firmware_protocol.contract import PERIOD_S, SPEED_WINDOW_TICKS
from firmware_protocol.frames import BrakeCommand, FirmwareState, Request
from firmware_protocol.pwm import PWM_LEVELS

from firmware_harness import CoreRig
from helpers import FIRMWARE_NAME, Client, RigSimProcess, record_fault

FIRMWARES = ["c", "python"]


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_the_firmware_clamps_the_brake_duty_whatever_the_controller_sends(firmware):
    rig = CoreRig(firmware)
    rig.spin_up()
    applied = []
    for _ in range(20):
        rig.command(Request.BRAKE, brake_raw=PWM_LEVELS)   # duty 1.0
        applied.append(rig.out.brake_pwm)
    assert max(applied) == rig.limits.brake_clamp_pwm == 2866  # 0.7 x 4095, rounded down
    record_fault("rig", f"brake duty 1.0 sent to a firmware clamped at 0.7, {FIRMWARE_NAME[firmware]}",
                 "the firmware clamps it too", f"applied duty {max(applied) / PWM_LEVELS:.4f} ({max(applied)} "
                 f"of {PWM_LEVELS} PWM counts) in each of 20 commands")


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_the_firmware_trips_on_overspeed_and_zeroes_both_outputs(firmware):
    rig = CoreRig(firmware)
    rig.command(Request.RESET)
    rig.command(Request.SPIN_UP, drive_raw=PWM_LEVELS)
    over = rig.limits.overspeed_counts
    rig.speed(over - 10)                          # 1 count per tick below the trip ...
    rig.tick(SPEED_WINDOW_TICKS)
    rig.command(Request.BRAKE, brake_raw=2000)
    assert rig.state is FirmwareState.BRAKING and not rig.field("fault_overspeed")
    rig.speed(over + 10)                          # ... then 1 count per tick above it
    ticks = 0
    while rig.state is not FirmwareState.SAFE and ticks < 2 * SPEED_WINDOW_TICKS:
        rig.tick()
        ticks += 1
    assert rig.state is FirmwareState.SAFE and rig.field("fault_overspeed")
    # The trip's latency bound: the window's counts pass the limit within one window of the speed doing so.
    assert ticks <= SPEED_WINDOW_TICKS
    assert rig.out.brake_pwm == 0 and rig.out.drive_pwm == 0
    rig.command(Request.RESET)
    assert rig.state is FirmwareState.SAFE        # not until the road wheel has stopped
    record_fault("rig", f"road wheel above the rig's 2344 rpm trip, {FIRMWARE_NAME[firmware]}",
                 f"firmware SAFE within the speed window ({SPEED_WINDOW_TICKS * PERIOD_S * 1000:.0f} ms), drive "
                 "and brake off, RESET refused until the wheel stops",
                 f"SAFE {ticks * PERIOD_S * 1000:.0f} ms after the speed passed the trip by 1 count a tick; "
                 "RESET refused while turning")


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_the_firmware_brakes_fully_below_the_minimum_speed_whatever_the_controller_sends(firmware):
    rig = CoreRig(firmware)
    rig.spin_up()
    minimum = rig.limits.min_speed_counts
    rig.speed(minimum + 20)
    for _ in range(SPEED_WINDOW_TICKS):
        rig.command(Request.BRAKE, brake_raw=0, drive_raw=PWM_LEVELS)  # no brake, full drive asked
    assert rig.state is FirmwareState.BRAKING and rig.out.brake_pwm == 0 and rig.out.drive_pwm == 0
    rig.speed(minimum - 20)
    outputs = []
    for _ in range(3 * SPEED_WINDOW_TICKS):
        rig.command(Request.BRAKE, brake_raw=0, drive_raw=PWM_LEVELS)
        outputs.append((rig.state, rig.out.brake_pwm, rig.out.drive_pwm))
    full = [o for o in outputs if o[0] is FirmwareState.FULL_BRAKE]
    assert full and outputs[-1][0] is FirmwareState.FULL_BRAKE
    assert all(b == rig.limits.brake_clamp_pwm and d == 0 for _, b, d in full)
    first = outputs.index(full[0]) + 1
    assert first <= SPEED_WINDOW_TICKS
    record_fault("rig", f"below the minimum speed, the controller asking no brake and full drive, "
                 f"{FIRMWARE_NAME[firmware]}", "full brake (the clamp), drive off, whatever the controller sends",
                 f"FULL_BRAKE {first} ms after the speed fell below it; brake {full[0][1]} of {PWM_LEVELS} PWM counts, "
                 f"drive 0, in all {len(full)} commands after")


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_bad_frames_reach_the_firmware_counted_and_flagged(firmware):
    rig = CoreRig(firmware)
    rig.command(Request.RESET)
    good = BRAKE_COMMAND.pack_raw((int(Request.IDLE), 7, 0, 0, 0, 0))
    bad = [good[:5], None, bytes((good[0] ^ 0x40,)) + good[1:], BRAKE_COMMAND.pack_raw((9, 7, 0, 0, 0, 0))]
    for data in bad:
        assert rig.frame(BRAKE_COMMAND.frame_id, data).frames == ()  # never answered, never acted on
    rig.tick(10)
    status = rig.statuses()[-1]
    assert status.bad_frames == len(bad) and status.fault_bad_frames == 1 and rig.state is FirmwareState.IDLE
    record_fault("rig", f"short, missing, corrupted and undefined commands, {FIRMWARE_NAME[firmware]}",
                 "each refused, counted in RigStatus, never answered nor acted on",
                 f"RigStatus BadFrames {status.bad_frames} of {len(bad)}, FaultBadFrames set; no reply; IDLE")


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_stale_resets_replayed_mid_spin_up_are_never_acted_on(tmp_path, firmware):
    with RigSimProcess("--clock", "lockstep", "--firmware", firmware, out=tmp_path) as rig:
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
    said = json.loads((tmp_path / "emulator.json").read_text())
    rx = said["brake_command_rx"]
    assert said["firmware"] == firmware and rx["STALE"] == 3 and rx["OK"] == len(sent)
    record_fault("rig", f"old RESETs replayed mid-spin-up, counters 0-2 ahead, valid CRC, {FIRMWARE_NAME[firmware]}",
                 "never acted on, counted", f"firmware stayed in SPIN_UP; {rx['STALE']} of 3 counted STALE, "
                 f"all {rx['OK']} genuine commands taken")
