"""SIGINT (as a terminal's Ctrl-C sends it: to the whole process group) and SIGTERM (to
the controller alone) in every phase of a run: the safe command is sent, the files are
complete, the summary says why, the exit code is 3 and no child is left running."""

import csv
import json
import os
import queue
import signal
import subprocess
import threading
import time

import can
import pytest

from firmware_protocol.codec import BRAKE_COMMAND
from firmware_protocol.frames import Request

from helpers import BIN, ROOT, counted_external_stall, free_port, hil_config, record_fault, telemetry_lost_nothing

pytestmark = pytest.mark.realtime
SAFE_WITHIN_MS = 2.0  # docs/safety.md; measured 0.2-1.1 ms over the ten loop phases (2026-12-17)

# phase: (what the run prints when it is there, seconds to wait after that)
PHASES = {"start-up": (None, 0.0), "RESTART": ("abs-hil: ", 0.3), "SPIN_UP": ("phase SPIN_UP", 1.0),
          "ABS": ("phase ABS", 0.3), "FULL_BRAKE": ("phase FULL_BRAKE", 0.5)}


def start(tmp_path, phase):
    port = free_port()
    # RESTART: nobody answers, so the controller waits up to 1 s in it
    cfg = hil_config(tmp_path, port, **({"emulator__start": False} if phase == "RESTART" else {}))
    out = tmp_path / "run"
    proc = subprocess.Popen([str(BIN / "abs-hil"), "run", "--config", str(cfg), "--rerun", "off", "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)  # its own group, as a shell gives a foreground job
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()
    return proc, out, port, lines


def wait_for(phase, proc, out, lines, timeout=30.0):
    marker, after_s = PHASES[phase]
    end = time.monotonic() + timeout
    seen = []
    while time.monotonic() < end and proc.poll() is None:
        if marker is None:
            if (out / "config.yaml").exists():  # written just before the logger and the emulator start
                return seen
            time.sleep(0.005)
            continue
        try:
            line = lines.get(timeout=0.1)
        except queue.Empty:
            continue
        seen.append(line)
        if line.startswith(marker):
            time.sleep(after_s)
            return seen
    raise AssertionError(f"never reached {phase}: {''.join(seen)}")


def left_running(port, out) -> list[str]:
    found = subprocess.run(["pgrep", "-af", f"--port {port}|{out}"], capture_output=True, text=True).stdout
    return [line for line in found.splitlines() if "pgrep" not in line]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("phase", list(PHASES))
def test_a_signal_in_any_phase_ends_the_run_in_order(tmp_path, phase, sig):
    for attempt in range(2):
        proc, out, port, lines = start(tmp_path / f"a{attempt}", phase)
        try:
            wait_for(phase, proc, out, lines)
        except AssertionError:
            if proc.poll() is None:  # still running, yet it never got there
                proc.kill()
                raise
        if proc.poll() is None:
            break
        # Ended before the signal: only a proven external stall (counted) earns a second run.
        summary = json.loads((out / "summary.json").read_text())
        assert not attempt and counted_external_stall(f"{sig.name} in {phase}", summary), summary["result"]
    sent, sent_wall = time.monotonic(), time.time()
    if sig is signal.SIGINT:
        os.killpg(proc.pid, sig)  # Ctrl-C: the controller and the children in its group
    else:
        proc.send_signal(sig)
    proc.wait(timeout=30)
    exit_s = time.monotonic() - sent
    time.sleep(0.2)  # the reader thread drains the last lines
    output = "".join(lines.queue)
    assert proc.returncode == 3, output

    summary = json.loads((out / "summary.json").read_text())
    assert summary["result"] == f"interrupted by {sig.name}; safe command sent"
    sent_frames = [m for m in can.CanutilsLogReader(str(out / "can.log")) if m.arbitration_id == BRAKE_COMMAND.frame_id]
    commands = [BRAKE_COMMAND.decode(bytes(m.data)) for m in sent_frames]
    assert all(c.request is Request.RELEASE and c.brake_duty == 0 and c.drive_duty == 0 for c in commands[-5:])
    if phase == "start-up":  # nothing but the safe command, not even the first RESET
        assert {c.request for c in commands} == {Request.RELEASE}
    safe_ms = max(0.0, (sent_frames[-5].timestamp - sent_wall) * 1000)  # 0: the signal came before the loop
    if phase != "start-up":
        # The signal is seen as the next cycle begins: one period, plus that wake-up's lateness.
        assert safe_ms <= SAFE_WITHIN_MS, f"the safe command went out {safe_ms:.1f} ms after the signal"
    with open(out / "trace.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == summary["telemetry"]["trace_rows"] and not (out / "trace.csv.part").exists()
    telemetry_lost_nothing(out)
    if phase != "RESTART":  # rig-sim stopped in order: exit 0, its summary written
        ticks = json.loads((out / "emulator.json").read_text())["ticks"]
        # From start-up the loop's 5 safe cycles can end before the emulator's first tick.
        assert summary["emulator_exit_code"] == 0 and (ticks > 0 or phase == "start-up"), (summary, ticks)
    assert not left_running(port, out)
    # the phase before the FAULT rows of the safe commands; none if the loop had not started
    phase_at_signal = rows[-6]["phase"] if len(rows) > 6 else "before the loop"
    expected = ("only the safe command once the start-up has finished" if phase == "start-up" else
                f"safe command within {SAFE_WITHIN_MS:g} ms")
    record_fault("signal", f"{sig.name} in {phase}", f"{expected}, files complete (nothing lost), summary, exit 3, "
                 "no child left", f"first of 5 safe commands {safe_ms:.1f} ms after the signal (in {phase_at_signal}); "
                 f"exit 3 after {exit_s:.2f} s", order=list(PHASES).index(phase), exit_s=exit_s, safe_ms=safe_ms)
