"""Either side killed (SIGKILL) mid-brake: the other side reaches its safe state in time."""

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import can
import numpy as np
import pytest

from abs_hil.records.trace import read_csv
from abs_hil.safety.supervisor import FaultKind
from firmware_protocol.bus import BusConfig, open_bus
from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS
from firmware_protocol.contract import (
    CONTROLLER_MAX_MISSED_REPLIES,
    FIRMWARE_REPLY_BUDGET_US,
    PERIOD_S,
    REPLY_DELAY_MAX_US,
    WATCHDOG_TIMEOUT_S,
)
from firmware_protocol.frames import FirmwareState
from firmware_protocol.run_files import TRUTH_CSV
from rig_sim.bus_record import unwrap_cycles
from rig_sim.config import FIRMWARE_DEFAULT

from helpers import (
    BIN,
    FIRMWARE_NAME,
    ROOT,
    counted_external_stall,
    free_port,
    hil_config,
    record_fault,
    telemetry_lost_nothing,
)

pytestmark = pytest.mark.realtime


def start_run(tmp_path, port, firmware: str = FIRMWARE_DEFAULT):
    cfg = hil_config(tmp_path, port)
    out = tmp_path / "run"
    proc = subprocess.Popen([str(BIN / "abs-hil"), "run", "--config", str(cfg), "--quiet", "--out", str(out),
                             "--set", f"emulator.firmware={firmware}"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, out


BRAKING_WAIT_S = 30.0  # the launch to braking: about 5 s on an idle machine


def braking_run(tmp_path, what: str, firmware: str = FIRMWARE_DEFAULT):
    """A run that is braking now: its rig's RigStatus said BRAKING half a second ago (a fixed
    5.5 s from the launch killed one still spinning up in a make test, AMD VM, 2026-12-22).
    One that ended before is run again once, and counted, only if a proven external stall
    ended it; else, or a second time, the test fails: it never passes with nothing tested."""
    for attempt in range(2):
        port = free_port()
        with open_bus(BusConfig(port=port)) as bus:  # before the run: its first RigStatus is heard
            proc, out = start_run(tmp_path / f"a{attempt}", port, firmware)
            braked_at = rig_reports(bus, FirmwareState.BRAKING, proc, BRAKING_WAIT_S)
        if braked_at is not None:
            # Half a second into braking by the frame's own stamp: a listener held off its CPU
            # reads the stream behind, and then sleeps less.
            time.sleep(max(0.5 - (time.time() - braked_at), 0.0))
            if proc.poll() is None:
                return proc, out, port
        assert proc.poll() is not None, f"the rig did not report BRAKING within {BRAKING_WAIT_S:g} s"
        summary = json.loads((out / "summary.json").read_text())
        assert not attempt and counted_external_stall(what, summary), f"the run ended before the kill: " \
            f"{summary['result']}"
    raise AssertionError("unreachable")


def rig_reports(bus: can.BusABC, state: FirmwareState, proc: subprocess.Popen, timeout_s: float) -> float | None:
    """The kernel stamp (wall clock) of the first RigStatus with `state` heard within timeout_s
    while proc runs; None if none was."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id == RIG_STATUS.frame_id and \
                RIG_STATUS.decode(bytes(msg.data)).state is state:
            return msg.timestamp
    return None


def unwrapped(cycle_counter: np.ndarray) -> np.ndarray:
    """truth.csv's cycle column (the CycleCounter; -1 before the first command) as the loop's
    cycle number k, which starts at 0: the first command's counter is its k."""
    seen = cycle_counter >= 0
    full = cycle_counter.copy()
    full[seen] = unwrap_cycles(cycle_counter[seen].astype(int).tolist()) + cycle_counter[seen][0]
    return full


def emulator_pid(port):
    found = subprocess.run(["pgrep", "-f", f"rig-sim .*--port {port}"], capture_output=True, text=True).stdout.split()
    assert found, "no rig-sim child found"
    return int(found[0])


def test_emulator_killed_mid_brake_is_detected_and_the_run_folder_is_complete(tmp_path):
    proc, out, port = braking_run(tmp_path, "emulator kill")
    os.kill(emulator_pid(port), signal.SIGKILL)
    killed = time.monotonic()
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 1, err
    assert "no usable WheelEncoders reply" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fault"]["kind"] == FaultKind.REPLIES_LOST.value
    messages = list(can.CanutilsLogReader(str(out / "can.log")))
    assert len(messages) > 1000
    safe = [m for m in messages[-10:] if m.arbitration_id == 0x100]
    assert safe and all(bytes(m.data)[1] >> 4 == 4 for m in safe[-5:])  # Request RELEASE
    trace = (out / "trace.csv").read_text().splitlines()
    assert len(trace) - 1 == summary["telemetry"]["trace_rows"]
    telemetry_lost_nothing(out)
    exit_s = time.monotonic() - killed
    last_reply = max(i for i, m in enumerate(messages) if m.arbitration_id == 0x101)
    after = [m for m in messages[last_reply:] if m.arbitration_id == 0x100]
    safe_ms = (after[-5].timestamp - messages[last_reply].timestamp) * 1000  # the first of the 5 safe commands
    record_fault("kill", "emulator killed (SIGKILL) mid-brake", "detected within the give-up "
                 f"({CONTROLLER_MAX_MISSED_REPLIES} cycles), safe command, exit 1, complete run folder",
                 f"safe command {safe_ms:.0f} ms after the last reply; exit 1 {exit_s:.2f} s after the kill; "
                 f"{len(messages)} frames in can.log", safe_ms=safe_ms)
    assert safe_ms <= CONTROLLER_MAX_MISSED_REPLIES + 15  # cycles of 1 ms, a few of them overrun


@pytest.mark.parametrize("firmware", ["c", "python"])
def test_controller_killed_mid_brake_puts_the_rig_in_safe_within_the_watchdog(tmp_path, firmware):
    proc, out, port = braking_run(tmp_path, "controller kill", firmware)
    rig = None
    try:
        rig = emulator_pid(port)
        with open_bus(BusConfig(port=port)) as bus:
            last_command = safe_at = None
            listening = time.monotonic()
            while time.monotonic() - listening < 0.05:  # hear the loop's commands before the kill
                msg = bus.recv(0.01)
                if msg is not None and msg.arbitration_id == BRAKE_COMMAND.frame_id:
                    last_command = msg.timestamp
            proc.kill()
            killed = time.monotonic()
            while time.monotonic() - killed < 2.0 and safe_at is None:
                msg = bus.recv(0.1)
                if msg is None:
                    continue
                if msg.arbitration_id == BRAKE_COMMAND.frame_id:
                    last_command = msg.timestamp  # this listener's kernel stamp, as the rig's would be
                elif msg.arbitration_id == RIG_STATUS.frame_id and last_command is not None:
                    status = RIG_STATUS.decode(bytes(msg.data))
                    if status.state is FirmwareState.SAFE:
                        assert status.fault_watchdog  # the watchdog, not the overspeed trip
                        safe_at = msg.timestamp
        assert safe_at is not None, "the rig never reported SAFE"
        latency = safe_at - last_command  # from the frames' own stamps: the last command heard, the first SAFE
        # The orphaned logger finishes the files, and the orphaned emulator stops by itself.
        while time.monotonic() - killed < 5.0 and (not (out / "telemetry.json").exists() or alive(rig)):
            time.sleep(0.05)
        gone_s = time.monotonic() - killed
        assert json.loads((out / "telemetry.json").read_text())["orphaned"] is True
        assert (out / "trace.csv").exists() and len(list(can.CanutilsLogReader(str(out / "can.log")))) > 1000
        assert not alive(rig), "rig-sim outlived the controller that started it"
        telemetry_lost_nothing(out)
        # The watchdog trips 50 ms after the last command, and RigStatus says so within a
        # status period; one firmware tick on each, as the rig counts time in ticks.
        assert latency <= WATCHDOG_TIMEOUT_S + RIG_STATUS.cycle_time_s + 2 * PERIOD_S, latency
        record_fault("kill", f"controller killed (SIGKILL) mid-brake, {FIRMWARE_NAME[firmware]}",
                     f"rig SAFE (its watchdog) within "
                     f"{WATCHDOG_TIMEOUT_S * 1000:.0f} ms plus one status period and a tick on each of the last "
                     "command; files finished, nothing lost",
                     f"RigStatus SAFE {latency * 1000:.1f} ms after the last command "
                     f"(frame stamps); trace.csv and can.log finished by the orphaned logger; rig-sim gone "
                     f"{gone_s:.1f} s after the kill", safe_ms=latency * 1000)
    finally:
        proc.kill()
        proc.wait()
        if rig is not None and alive(rig):
            os.kill(rig, signal.SIGTERM)


def alive(pid: int) -> bool:
    """True while the process exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (FileNotFoundError, IndexError):
        return False


def test_an_emulator_held_off_its_cpu_mid_brake_is_counted_against_the_reply_budget(tmp_path):
    """The firmware's 200 us reply budget (firmware_protocol/README.md) is checked from its own
    RigTiming reports: a 10 ms SIGSTOP of the emulator (a machine stall seen by one process)
    makes the commands that arrived meanwhile be answered late, and the run says so."""
    for attempt in range(2):
        proc, out, port = braking_run(tmp_path / f"b{attempt}", "emulator SIGSTOP")
        rig = emulator_pid(port)
        stopped_unix_s = time.time()
        os.kill(rig, signal.SIGSTOP)
        time.sleep(0.010)
        os.kill(rig, signal.SIGCONT)
        stdout, err = proc.communicate(timeout=60)
        summary = json.loads((out / "summary.json").read_text())
        if proc.returncode == 0 or attempt or not counted_external_stall("emulator SIGSTOP", summary):
            break
    frames, emulator = summary["frames"], json.loads((out / "emulator.json").read_text())
    # The cycles sent during the stop, from the loop's t0; truth.csv has each one's reply delay.
    k_stop = round((stopped_unix_s - json.loads((out / "run.json").read_text())["loop"]["t0_unix_s"]) / PERIOD_S)
    truth = read_csv(out / TRUTH_CSV)
    cycle = unwrapped(truth["cycle"])
    during = truth["reply_latency_us"][(cycle >= k_stop) & (cycle <= k_stop + 5)]
    worst_during_us = float(np.nanmax(during))
    over = frames["firmware_windows_over_reply_budget"]
    record_fault("stall", "emulator process stopped (SIGSTOP) 10 ms mid-brake",
                 f"ridden out; its late replies counted against the {FIRMWARE_REPLY_BUDGET_US} us budget by both "
                 "sides; STOPPED", f"{summary['result'].split(';')[0]}; the commands sent in the stop answered up "
                 f"to {worst_during_us / 1000:.1f} ms late; over the run rig-sim counted "
                 f"{emulator['replies_over_budget']} of {emulator['replies']} replies over budget, the controller "
                 f"{over} RigTiming windows", over=over)
    assert proc.returncode == 0, err
    # A command sent 1 ms into the stop waits about 9 ms (a bound at half that; truth.csv's
    # delays do not saturate, RigTiming's do at 4095 us).
    assert worst_during_us >= 5000, during
    assert frames["firmware_reply_delay_max_us"] == REPLY_DELAY_MAX_US
    assert emulator["replies_over_budget"] >= 5  # about 10 commands arrived during the stop
    assert 1 <= over <= frames["rig_timing"]["OK"] + frames["rig_timing"]["OK_SOME_LOST"]
    assert f"later than its {FIRMWARE_REPLY_BUDGET_US} us budget in {over} of" in stdout
