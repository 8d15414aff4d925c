"""Two controllers, or two rigs, on one bus: the second run on a host-local bus is refused
before it sends anything, naming the first (firmware_protocol/bus_lock.py); a BrakeCommand
that this run did not send, as another host's controller would put on a real bus, ends the
run with the safe command (abs_hil/safety/cycle.py); its own, echoed back late, does not."""

import json
import subprocess
import sys
import time

import can
import pytest

from abs_hil.safety.supervisor import FaultKind
from firmware_protocol.bus import BusConfig
from firmware_protocol.codec import BRAKE_COMMAND
from firmware_protocol.contract import CYCLE_COUNTER_MODULO
from firmware_protocol.frames import Request

from helpers import (
    BIN,
    ROOT,
    Client,
    free_port,
    held,
    hil_config,
    realtime_run,
    record_fault,
    rig_ended_safe,
    run_cli,
    wait_held,
)

pytestmark = pytest.mark.realtime


def start_run(cfg, out):
    return subprocess.Popen([str(BIN / "abs-hil"), "run", "--config", str(cfg), "--quiet", "--rerun", "off",
                             "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_second_run_or_emulator_on_the_same_bus_is_refused_before_it_sends_anything(tmp_path):
    port = free_port()
    bus = BusConfig(port=port)
    cfg = hil_config(tmp_path, port)
    first = start_run(cfg, tmp_path / "first")
    try:
        wait_held(bus, "rig", first)  # the first run's emulator is up: its controller holds the bus already
        assert held(bus, "controller")
        heard = []
        with can.Bus(interface="udp_multicast", channel=bus.channel, port=port, hop_limit=0) as listener:
            start = time.monotonic()
            second = run_cli("abs-hil", "run", "--config", str(cfg), "--quiet", "--rerun", "off",
                             "--out", str(tmp_path / "second"))
            took_s = time.monotonic() - start
            emulator = run_cli("rig-sim", "--port", str(port), "--duration", "1")
            # what went out meanwhile: the first run's commands only, each cycle's counter once
            while (msg := listener.recv(0.0)) is not None:
                if msg.arbitration_id == BRAKE_COMMAND.frame_id:
                    heard.append(BRAKE_COMMAND.decode(bytes(msg.data)).cycle_counter)
        _, first_err = first.communicate(timeout=60)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert second.returncode == 4, second.stderr
    assert second.stderr.count("\n") == 1, second.stderr  # one line
    assert f"another controller (abs-hil) is on udp_multicast {bus.channel} port {port}" in second.stderr  # hop_limit 0
    assert f"pid {first.pid} (abs-hil run" in second.stderr and "--set bus.port=N" in second.stderr
    assert not (tmp_path / "second").exists()  # refused before its folder, its emulator and its first command
    assert emulator.returncode == 1 and "another rig emulator (rig-sim) is on" in emulator.stderr, emulator.stderr
    assert len(heard) == len(set(heard)) > 0  # a second controller's counters would repeat the first's
    summary = json.loads((tmp_path / "first" / "summary.json").read_text())
    assert first.returncode == 0 and summary["result"] == "STOPPED", first_err
    assert summary["frames"]["foreign_commands"] == 0
    record_fault("bus", "a second run, and a second rig-sim, on the same host-local bus",
                 "refused before anything is sent, naming the first; exit 4 (rig-sim 1); the first run unharmed",
                 f"exit 4 after {took_s:.2f} s naming pid {first.pid}, no run folder; rig-sim exit 1; "
                 f"the first STOPPED; of its commands a listener kept meanwhile ({len(heard)}) no cycle "
                 "counter twice", took_s=took_s)


def test_a_brake_command_this_run_did_not_send_ends_it_with_the_safe_command(tmp_path):
    port = free_port()
    cfg = hil_config(tmp_path, port)
    out = tmp_path / "run"
    run = start_run(cfg, out)
    other = Client(port)  # another host's controller on a real bus: one RELEASE of its own
    try:
        wait_held(BusConfig(port=port), "rig", run)
        time.sleep(2.0)  # into the run's spin-up (about 4 s of it)
        other.send(Request.RELEASE)
        _, err = run.communicate(timeout=60)
    finally:
        other.bus.shutdown()
        if run.poll() is None:
            run.kill()
            run.wait()
    summary = json.loads((out / "summary.json").read_text())
    assert run.returncode == 1, err
    assert summary["fault"]["kind"] == FaultKind.SECOND_CONTROLLER.value, summary["fault"]
    assert "another controller is on the bus" in err
    assert summary["frames"]["foreign_commands"] == 1
    sent = [BRAKE_COMMAND.decode(bytes(m.data)) for m in can.CanutilsLogReader(str(out / "can.log"))
            if m.arbitration_id == BRAKE_COMMAND.frame_id and not m.is_rx]
    fault_cycle = summary["fault"]["cycle"]
    # The fault cycle's command the last one computed before (driving the wheel up), then the
    # 5 safe commands from the next cycle on, and nothing else
    assert sent[-6].cycle_counter == fault_cycle % CYCLE_COUNTER_MODULO and sent[-6].drive_duty > 0
    assert all(c.request is Request.RELEASE and c.brake_duty == 0 and c.drive_duty == 0 for c in sent[-5:])
    rig = rig_ended_safe(out)
    replay = run_cli("abs-hil", "replay", str(out))  # the other's frame is in can.log: the same ending
    assert replay.returncode == 0 and "ending in the fault second_controller" in replay.stdout, replay.stdout
    record_fault("bus", "a BrakeCommand this run did not send (a second controller)",
                 "FAULT second_controller in the cycle it is read, safe command, exit 1; replays the same",
                 f"FAULT in cycle {fault_cycle}, then 5 RELEASE and nothing else; {rig}; exit 1; "
                 "abs-hil replay: every command identical, the same fault")


def test_its_own_commands_echoed_back_cycles_late_are_not_another_controller(tmp_path):
    # The loop held up after each of 15 sends mid-brake, past the reply deadline: it reads
    # nothing in those cycles and skips the next deadline, 30 periods without a reply (20 holds,
    # as before e35cf44, are 40 and more: the give-up). Where a bus echoes its commands they are
    # read cycles later (a realtime identify's coast-down once stopped on them after a 50 ms
    # stall, on python-can's udp_multicast); the host-local bus (hop_limit 0, hil_config's) now
    # drops them in the kernel (test_udp_bus.py), and the loop's own check (loop._sent_here)
    # stays for buses that do not.
    attempt = iter(range(2))

    def start():
        run_dir = tmp_path / f"attempt{next(attempt)}"
        out = run_dir / "run"
        result = subprocess.run([sys.executable, str(ROOT / "tests/inject.py"), "send-held:300:15", "--", "run",
                                 "--config", str(hil_config(run_dir)), "--quiet", "--rerun", "off", "--out", str(out)],
                                cwd=ROOT, capture_output=True, text=True, timeout=120)
        return result, json.loads((out / "summary.json").read_text())

    result, summary = realtime_run("own echoes read late", start)  # again once only on a proven stall
    assert summary["frames"]["foreign_commands"] == 0 and summary["fault"] is None, summary["fault"]
    assert result.returncode == 0 and summary["result"] == "STOPPED", result.stderr
    # The holds did cost the loop cycles (measured 49-146 missed of them, the rest the machine's)
    assert summary["missed_cycles"] >= 10
