"""Either side killed (SIGKILL) mid-brake: the other side reaches its safe state in time."""

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import can
import pytest

from helpers import BIN, ROOT, counted_external_stall, free_port, hil_config, record_fault
from abs_hil.supervisor import FaultKind
from firmware_protocol.bus import BusConfig, open_bus
from firmware_protocol.codec import RIG_STATUS
from firmware_protocol.contract import CONTROLLER_MAX_MISSED_REPLIES, WATCHDOG_TIMEOUT_S
from firmware_protocol.frames import FirmwareState

pytestmark = pytest.mark.realtime


def start_run(tmp_path, port):
    cfg = hil_config(tmp_path, port)
    out = tmp_path / "run"
    proc = subprocess.Popen([str(BIN / "abs-hil"), "run", "--config", str(cfg), "--quiet", "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, out


def ended_before_the_kill(proc, out, what: str) -> bool:
    """A run must still be braking when it is killed; only a proven external stall (counted)
    excuses one that ended before."""
    if proc.poll() is None:
        return False
    summary = json.loads((out / "summary.json").read_text())
    assert counted_external_stall(what, summary), f"the run ended before the kill: {summary['result']}"
    return True


def emulator_pid(port):
    found = subprocess.run(["pgrep", "-f", f"rig-sim .*--port {port}"], capture_output=True, text=True).stdout.split()
    assert found, "no rig-sim child found"
    return int(found[0])


def test_emulator_killed_mid_brake_is_detected_and_the_run_folder_is_complete(tmp_path):
    port = free_port()
    proc, out = start_run(tmp_path, port)
    time.sleep(5.5)  # spin-up takes about 4.5 s: braking now
    if ended_before_the_kill(proc, out, "emulator kill"):
        return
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
    exit_s = time.monotonic() - killed
    last_reply = max(i for i, m in enumerate(messages) if m.arbitration_id == 0x101)
    after = [m for m in messages[last_reply:] if m.arbitration_id == 0x100]
    safe_ms = (after[-5].timestamp - messages[last_reply].timestamp) * 1000  # the first of the 5 safe commands
    record_fault("kill", "emulator killed (SIGKILL) mid-brake", "detected within the give-up "
                 f"({CONTROLLER_MAX_MISSED_REPLIES} cycles), safe command, exit 1, complete run folder",
                 f"safe command {safe_ms:.0f} ms after the last reply; exit 1 {exit_s:.2f} s after the kill; "
                 f"{len(messages)} frames in can.log", safe_ms=safe_ms)
    assert safe_ms <= CONTROLLER_MAX_MISSED_REPLIES + 15  # cycles of 1 ms, a few of them overrun


def test_controller_killed_mid_brake_puts_the_rig_in_safe_within_the_watchdog(tmp_path):
    port = free_port()
    proc, out = start_run(tmp_path, port)
    rig = None
    try:
        time.sleep(5.5)
        if ended_before_the_kill(proc, out, "controller kill"):
            return
        rig = emulator_pid(port)
        with open_bus(BusConfig(port=port)) as bus:
            proc.kill()
            killed = time.monotonic()
            safe_at = None
            while time.monotonic() - killed < 2.0 and safe_at is None:
                msg = bus.recv(0.1)
                if msg is not None and msg.arbitration_id == RIG_STATUS.frame_id:
                    if RIG_STATUS.decode(bytes(msg.data)).state is FirmwareState.SAFE:
                        safe_at = time.monotonic()
        assert safe_at is not None, "the rig never reported SAFE"
        latency = safe_at - killed
        # The orphaned logger finishes the files, and the orphaned emulator stops by itself.
        while time.monotonic() - killed < 5.0 and (not (out / "telemetry.json").exists() or alive(rig)):
            time.sleep(0.05)
        gone_s = time.monotonic() - killed
        assert json.loads((out / "telemetry.json").read_text())["orphaned"] is True
        assert (out / "trace.csv").exists() and len(list(can.CanutilsLogReader(str(out / "can.log")))) > 1000
        assert not alive(rig), "rig-sim outlived the controller that started it"
        record_fault("kill", "controller killed (SIGKILL) mid-brake", f"rig SAFE within the watchdog "
                     f"({WATCHDOG_TIMEOUT_S * 1000:.0f} ms) plus one status period; files finished",
                     f"RigStatus SAFE {latency * 1000:.1f} ms after the kill; trace.csv and can.log finished "
                     f"by the orphaned logger; rig-sim gone {gone_s:.1f} s after the kill", safe_ms=latency * 1000)
        assert latency <= WATCHDOG_TIMEOUT_S + 0.010 + 0.030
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
