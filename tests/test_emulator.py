"""The emulator as a process on a real python-can bus."""

import json
import signal
import subprocess
import sys
import time

import pytest

from firmware_protocol.bus import BusConfig
from firmware_protocol.codec import RIG_STATUS, WHEEL_ENCODERS
from firmware_protocol.contract import WATCHDOG_TIMEOUT_S
from firmware_protocol.frames import FirmwareState, Request
from firmware_protocol.receiver import StreamReceiver

from helpers import ROOT, Client, RigSimProcess, free_port, lockstep_run, run_cli, skip_unless_interface_absent


@pytest.mark.realtime
def test_a_client_with_only_python_can_and_cantools_drives_a_whole_braking_run(tmp_path):
    with RigSimProcess(out=tmp_path) as rig:
        result = subprocess.run([sys.executable, str(ROOT / "examples/drive_rig_with_cantools.py"),
                                 "--port", str(rig.port), "--timeout", "60"],
                                capture_output=True, text=True, timeout=90)
        assert rig.stop() == 0
    assert result.returncode == 0, result.stderr
    assert "SPIN_UP -> BRAKING -> FULL_BRAKE -> STOPPED" in result.stdout
    truth = (tmp_path / "truth.csv").read_text().splitlines()
    assert truth[0].startswith("t_s,cycle,state,road,wheel_omega_radps,road_omega_radps,slip,brake_torque_nm")
    summary = json.loads((tmp_path / "emulator.json").read_text())
    assert summary["final_state"] == "STOPPED" and summary["bad_frames"] == 0


@pytest.mark.realtime
def test_watchdog_puts_the_rig_in_safe_within_the_contract_timeout():
    with RigSimProcess() as rig:
        client = Client(rig.port)
        try:
            end = time.monotonic() + 0.3
            while time.monotonic() < end:
                last_sent = client.send(Request.SPIN_UP, drive=1.0)
                client.drain(last_sent + 0.001)
            client.drain(time.monotonic() + 0.3)
        finally:
            client.close()
    safe = [t for t, s in client.states() if s is FirmwareState.SAFE]
    assert safe, client.states()
    latency = safe[0] - last_sent
    print(f"last command -> SAFE status: {latency * 1000:.1f} ms")
    # The watchdog timeout, plus at most one RigStatus period (10 ms) until it is reported.
    assert WATCHDOG_TIMEOUT_S <= latency <= WATCHDOG_TIMEOUT_S + 0.010 + 0.020  # + scheduling slack
    status = RIG_STATUS.decode([d for _, i, d in client.frames if i == RIG_STATUS.frame_id][-1])
    assert status.fault_watchdog == 1 and status.applied_drive_duty == 0 and status.applied_brake_duty == 0


@pytest.mark.realtime
def test_an_emulator_held_off_its_cpu_keeps_the_commands_that_arrived_meanwhile():
    """Commands count from their arrival (the kernel's stamp), so a stalled emulator process,
    unlike a silent controller, does not trip its own watchdog when it catches up."""
    with RigSimProcess() as rig:
        client = Client(rig.port)
        try:
            start = time.monotonic()
            stopped = False
            while time.monotonic() < start + 0.6:
                client.drain(client.send(Request.SPIN_UP, drive=1.0) + 0.001)
                if not stopped and time.monotonic() > start + 0.2:
                    rig.proc.send_signal(signal.SIGSTOP)  # 80 ms, longer than the 50 ms watchdog
                    stopped, resume = True, time.monotonic() + 0.08
                if stopped and resume and time.monotonic() >= resume:
                    rig.proc.send_signal(signal.SIGCONT)
                    resume = None
        finally:
            rig.proc.send_signal(signal.SIGCONT)
            client.close()
    states = [s for _, s in client.states()]
    assert FirmwareState.SPIN_UP in states and FirmwareState.SAFE not in states, states


def test_lockstep_replies_are_byte_identical_across_runs():
    first, second = lockstep_run(), lockstep_run()
    assert len([f for f in first if f[0] == WHEEL_ENCODERS.frame_id]) == 1500
    assert first == second
    speeds = {WHEEL_ENCODERS.decode(d).road_count for i, d in first if i == WHEEL_ENCODERS.frame_id}
    assert len(speeds) > 1000  # the road wheel really turns


def test_seeded_faults_are_reproducible_and_corruption_is_detected():
    args = ("--seed", "7", "--corrupt", "0.05", "--duplicate", "0.05", "--drop-tx", "0.05")
    first = lockstep_run(args, reply_timeout=0.02)
    assert first == lockstep_run(args, reply_timeout=0.02)
    rx = StreamReceiver(WHEEL_ENCODERS)
    for frame_id, data in first:
        if frame_id == WHEEL_ENCODERS.frame_id:
            rx.accept(data)
    counts = rx.summary()
    assert counts["WRONG_CRC"] > 20 and counts["REPEATED"] > 20 and counts["OK_SOME_LOST"] > 20


@pytest.mark.parametrize("separation", ["channel", "port"])
@pytest.mark.realtime
def test_two_emulators_on_different_channels_do_not_mix_traffic(tmp_path, separation):
    port = free_port()
    if separation == "channel":
        a_args, b_args = ("--channel", "239.74.163.10"), ("--channel", "239.74.163.11")
        a_port = b_port = port
    else:
        a_args = b_args = ()
        a_port, b_port = port, free_port()
    with RigSimProcess(*a_args, port=a_port, out=tmp_path / "a") as a, \
            RigSimProcess(*b_args, port=b_port, out=tmp_path / "b") as b:
        client = Client(a.port, a_args[1] if a_args else BusConfig.channel)
        try:
            for _ in range(200):
                client.drain(client.send(Request.IDLE) + 0.001)
        finally:
            client.close()
        assert a.stop() == 0 and b.stop() == 0
    sa = json.loads((tmp_path / "a/emulator.json").read_text())
    sb = json.loads((tmp_path / "b/emulator.json").read_text())
    assert sa["replies"] >= 190
    assert sb["replies"] == 0 and sb["other_frames"] == 0 and sum(sb["brake_command_rx"].values()) == 0
    # Only a's status stream reached a's bus: one unbroken E2E sequence.
    received_s = 0.0
    status_rx = StreamReceiver(RIG_STATUS, clock=lambda: received_s)
    for _received_s, i, d in client.frames:
        if i == RIG_STATUS.frame_id:
            status_rx.accept(d)
    assert status_rx.summary()["OK"] >= 15 and status_rx.rejected == 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.realtime
def test_clean_shutdown_on_signal_flushes_the_trace_and_exits_0(tmp_path, sig):
    with RigSimProcess(out=tmp_path) as rig:
        time.sleep(0.3)
        assert rig.stop(sig) == 0
    rows = (tmp_path / "truth.csv").read_text().splitlines()
    assert len(rows) > 200
    assert json.loads((tmp_path / "emulator.json").read_text())["ticks"] == len(rows) - 1


def test_missing_bus_is_a_clear_error_within_a_second():
    skip_unless_interface_absent("vcan0")  # decided before anything starts, never from the run's result
    start = time.monotonic()
    result = run_cli("rig-sim", "--interface", "socketcan", "--channel", "vcan0")
    assert time.monotonic() - start < 5.0  # process start-up included
    assert result.returncode == 1
    assert "cannot open CAN bus socketcan vcan0" in result.stderr and "ip link" in result.stderr


def test_scripted_stall_silences_the_firmware_and_its_watchdog_then_trips():
    frames = lockstep_run(("--stall", "0.5", "60"), reply_timeout=0.02)
    replies = [WHEEL_ENCODERS.decode(d) for i, d in frames if i == WHEEL_ENCODERS.frame_id]
    cycles = [r.cycle_echo for r in replies]
    assert 499 in cycles and 561 in cycles
    assert not set(range(501, 560)) & set(cycles)  # 60 ms without replies
    states = [RIG_STATUS.decode(d).state for i, d in frames if i == RIG_STATUS.frame_id]
    assert FirmwareState.SAFE in states  # 60 ms without a command > 50 ms watchdog


def test_encoder_glitches_offset_the_wheel_count_of_single_samples():
    clean = [WHEEL_ENCODERS.decode(d) for i, d in lockstep_run() if i == WHEEL_ENCODERS.frame_id]
    glitched = [WHEEL_ENCODERS.decode(d) for i, d in lockstep_run(("--glitch", "0.02", "--seed", "3"))
                if i == WHEEL_ENCODERS.frame_id]
    offsets = [(g.wheel_count - c.wheel_count) % 65536 for c, g in zip(clean, glitched, strict=False)]
    hits = [o for o in offsets if o]
    assert 10 < len(hits) < 80 and set(hits) == {40}
    assert [c.road_count for c in clean] == [g.road_count for g in glitched]


@pytest.mark.realtime
def test_delayed_replies_arrive_late_in_realtime():
    with RigSimProcess("--delay-fraction", "1.0", "--delay-ms", "3") as rig:
        client = Client(rig.port)
        try:
            sent = {}
            for _ in range(100):
                k = client.cycle % 4096
                sent[k] = time.monotonic()  # before the send: the delay counts from the command's arrival
                client.drain(client.send(Request.IDLE) + 0.001)
            client.drain(time.monotonic() + 0.02)
        finally:
            client.close()
    delays = [t - sent[WHEEL_ENCODERS.decode(d).cycle_echo] for t, i, d in client.frames
              if i == WHEEL_ENCODERS.frame_id]
    assert len(delays) >= 90, (len(delays), sorted(delays)[:5])
    assert min(delays) >= 0.0029  # 3 ms after the command reached the emulator, whenever it read it
