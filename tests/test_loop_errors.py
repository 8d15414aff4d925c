"""No path leaves the brake on: an error inside the loop (the bus's send or recv, the
controller) mid-brake ends the run with the safe command, as a fault does, and the rig
takes it; where even the safe command cannot go out, the summary says that the firmware's
watchdog stops the rig, and it does. A summary is written when the logger dies too.

Each run is the real `abs-hil run` against a real rig-sim process on the host-local bus;
tests/inject.py injects the one fault into the controller's process."""

import json
import os
import signal
import subprocess
import sys
import time

import can
import pytest

from abs_hil.records.trace import read_csv
from abs_hil.safety.cycle import SAFE_COMMAND_CYCLES
from abs_hil.safety.supervisor import FaultKind
from firmware_protocol.codec import BRAKE_COMMAND
from firmware_protocol.contract import CYCLE_COUNTER_MODULO, PERIOD_S, WATCHDOG_TIMEOUT_S
from firmware_protocol.frames import Request

from helpers import BIN, ROOT, hil_config, record_fault, run_cli, summarizes_as_it_ran

pytestmark = pytest.mark.realtime
BRAKES_BEFORE = 300  # the fault comes 300 brake commands into ABS, mid-brake


def run_injected(tmp_path, fault: str):
    out = tmp_path / "run"
    result = subprocess.run([sys.executable, str(ROOT / "tests/inject.py"), fault, "--", "run", "--config",
                             str(hil_config(tmp_path)), "--quiet", "--rerun", "off", "--out", str(out)],
                            cwd=ROOT, capture_output=True, text=True, timeout=120)
    return result, json.loads((out / "summary.json").read_text()), out


def commands(out):
    """The BrakeCommands the controller sent, with their receive-side stamps (can.log)."""
    return [(m.timestamp, bytes(m.data)) for m in can.CanutilsLogReader(str(out / "can.log"))
            if m.arbitration_id == BRAKE_COMMAND.frame_id and not m.is_rx]


def after_last_brake(out):
    sent = commands(out)
    last = max(i for i, (_, d) in enumerate(sent) if BRAKE_COMMAND.decode(d).request is Request.BRAKE)
    return sent[last], sent[last + 1:]


@pytest.mark.parametrize("fault", ["send-error", "recv-error", "controller-error", "telemetry-error"])
def test_an_error_in_the_loop_mid_brake_ends_with_the_safe_command_the_rig_takes(tmp_path, fault):
    result, summary, out = run_injected(tmp_path, f"{fault}:{BRAKES_BEFORE}")
    assert result.returncode == 1, result.stderr[-2000:]
    last_line = result.stderr.splitlines()[-1]
    assert last_line == f"abs-hil run: {summary['result']}" and "Traceback" not in result.stderr
    assert last_line.startswith("abs-hil run: FAULT: internal error in cycle") and last_line.endswith(
        "; safe command sent")
    assert summary["fault"]["kind"] == FaultKind.INTERNAL.value
    assert summary["safe_stop"]["safe_commands_sent"] == SAFE_COMMAND_CYCLES
    assert "Traceback" in (out / "internal_error.txt").read_text()
    summarizes_as_it_ran(out)
    # can.log: after the last brake command, only the safe command, five times, counters going on.
    (t_brake, brake), safe = after_last_brake(out)
    assert len(safe) == SAFE_COMMAND_CYCLES
    decoded = [BRAKE_COMMAND.decode(d) for _, d in safe]
    assert all(c.request is Request.RELEASE and c.brake_duty == 0 and c.drive_duty == 0 for c in decoded)
    assert all(BRAKE_COMMAND.crc_ok(d) for _, d in safe)
    cycles = [c.cycle_counter for c in decoded]
    assert cycles == [(cycles[0] + i) % CYCLE_COUNTER_MODULO for i in range(SAFE_COMMAND_CYCLES)]
    safe_ms = (safe[0][0] - t_brake) * 1000
    # The first safe command leaves in the cycle after the last brake command: one period,
    # plus the wake-up's lateness (p99.9 about 0.2 ms here), plus the error's own cycle.
    assert safe_ms < 3 * PERIOD_S * 1000, safe_ms
    # The rig took them: its firmware went from BRAKING to IDLE on the RELEASE (the watchdog,
    # 50 ms on, never had to act), and its last state is IDLE.
    truth = read_csv(out / "truth.csv")
    states = list(truth["state"])
    assert "SAFE" not in states and states[-1] == "IDLE"
    assert states[max(i for i, s in enumerate(states) if s == "BRAKING") + 1] == "IDLE"
    assert json.loads((out / "emulator.json").read_text())["final_state"] == "IDLE"
    replay = run_cli("abs-hil", "replay", str(out))
    assert replay.returncode == 0 and "up to the internal error" in replay.stdout, replay.stdout
    names = {"send-error": "send raises ENOBUFS", "recv-error": "recv raises", "controller-error": "controller raises",
             "telemetry-error": "telemetry's ring raises"}
    record_fault("loop", f"{names[fault]} mid-brake", "safe command at once, the rig takes it; summary INTERNAL, "
                 "exit 1, one line", f"first of {SAFE_COMMAND_CYCLES} RELEASE {safe_ms:.1f} ms after the last BRAKE; "
                 "rig BRAKING -> IDLE, never SAFE; replay identical up to the error", order=10, safe_ms=safe_ms)


def test_a_bus_that_takes_nothing_more_leaves_the_rig_to_its_watchdog_and_says_so(tmp_path):
    result, summary, out = run_injected(tmp_path, f"send-dead:{BRAKES_BEFORE}")
    assert result.returncode == 1
    assert summary["safe_stop"]["safe_commands_sent"] == 0 and summary["safe_stop"]["first_send_error"]
    assert summary["result"].endswith(f"the rig's firmware watchdog stops it {WATCHDOG_TIMEOUT_S * 1000:.0f} ms after "
                                      "the last command it took")
    assert result.stderr.splitlines()[-1] == f"abs-hil run: {summary['result']}"
    # And the rig's watchdog did: SAFE within 50 ms of the last command it took, plus a tick.
    truth = read_csv(out / "truth.csv")
    cycle = truth["cycle"]
    took = len(cycle) - 1
    while cycle[took - 1] == cycle[-1]:  # the tick that took the last command (its counter wraps at 4096)
        took -= 1
    took_last = truth["t_s"][took]
    safe_at = truth["t_s"][list(truth["state"]).index("SAFE")]
    watchdog_ms = (safe_at - took_last) * 1000
    # Truth rows are 1 ms ticks: the command came in the tick before the one that shows it.
    assert WATCHDOG_TIMEOUT_S * 1000 - 1 <= watchdog_ms <= WATCHDOG_TIMEOUT_S * 1000 + 2, watchdog_ms
    assert json.loads((out / "emulator.json").read_text())["final_state"] == "SAFE"
    record_fault("loop", "bus takes no frame any more (bus-off) mid-brake", "summary says the watchdog stops the "
                 "rig; it does within 50 ms", f"no safe command could go out; rig SAFE (watchdog) {watchdog_ms:.0f} ms "
                 "after the last command it took; exit 1", order=11)


def test_a_ctrl_c_during_the_safe_stop_lets_it_finish_and_the_run_end_in_order(tmp_path):
    out = tmp_path / "run"
    # Its own process group, as a shell gives a foreground job: the Ctrl-C reaches it alone.
    proc = subprocess.Popen([sys.executable, str(ROOT / "tests/inject.py"), f"send-error-ctrl-c:{BRAKES_BEFORE}:10",
                             "--", "run", "--config", str(hil_config(tmp_path)), "--quiet", "--rerun", "off",
                             "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    _, err = proc.communicate(timeout=120)
    summary = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 3, err  # interrupted, after the safe stop had done its work
    assert summary["fault"]["kind"] == FaultKind.INTERNAL.value
    assert summary["safe_stop"]["safe_commands_sent"] == SAFE_COMMAND_CYCLES and summary["safe_stop"]["attempts"] > 5
    _, safe = after_last_brake(out)
    assert len(safe) == SAFE_COMMAND_CYCLES and all(BRAKE_COMMAND.decode(d).request is Request.RELEASE for _, d in safe)
    assert summary["emulator_exit_code"] == 0 and json.loads((out / "emulator.json").read_text())["final_state"] == \
        "IDLE"
    assert (out / "trace.csv").exists() and not (out / "trace.csv.part").exists()
    record_fault("loop", "Ctrl-C during the safe stop after a send error", "the safe stop finishes, the run ends in "
                 "order, exit 3", f"{SAFE_COMMAND_CYCLES} RELEASE after {summary['safe_stop']['attempts'] - 5} refused "
                 "sends; files complete, emulator stopped in order; exit 3", order=14)


def test_a_run_whose_logger_dies_still_ends_in_order_and_writes_its_summary(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([str(BIN / "abs-hil"), "run", "--config", str(hil_config(tmp_path)), "--quiet",
                             "--rerun", "off", "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)  # spinning up
    found = subprocess.run(["pgrep", "-f", f"abs_hil.runtime.logger .*{out}"], capture_output=True,
                           text=True).stdout.split()
    assert found, "no logger process found"
    os.kill(int(found[0]), signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    summary = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 0 and summary["result"] == "STOPPED", err
    assert not (out / "trace.csv").exists() and "trace.csv was not written" in summary["trace_missing"]
    assert summary["telemetry"] == {"error": "the logger wrote no statistics"}
    assert f"abs-hil run: {summary['trace_missing']}" in err.splitlines()
    # Ran on to its STOPPED long after the kill at about cycle 3000: a whole default run is 7880-8328
    # cycles (30 runs of abs-hil bench, 2026-12-24); it was held to 8000, which 7916 missed today
    assert summary["safe_commands_sent"] == SAFE_COMMAND_CYCLES and summary["cycles"] > 7000
    summarizes_as_it_ran(out)  # from the loop's run.json: there is no trace to read
    record_fault("loop", "telemetry logger killed (SIGKILL) mid-run", "the run ends in order, summary written, "
                 "the loss said", "STOPPED; summary.json from the loop's own counts, 'trace.csv was not written' "
                 "on stderr and in the summary", order=12)
