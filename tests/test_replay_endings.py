"""`abs-hil replay` checks the runs a maintainer most wants to replay: those ended by a
signal, an overrun, the time limit and a lost link. ControlCycle decides each from inputs
the trace records (the stop signal, the cycle index), so the replay reaches the same
fault in the same cycle and every command byte matches the recording."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from abs_hil.safety.supervisor import FaultKind

from helpers import BIN, ROOT, counted_external_stall, hil_config, record_fault, run_cli, summarizes_as_it_ran

pytestmark = pytest.mark.realtime
BRAKING_AT_S = 5.5  # spin-up takes about 4.5 s


def start(tmp_path, *prefix: str, **changes: object):
    out = tmp_path / "run"
    cmd = [*prefix, "run", "--config", str(hil_config(tmp_path, **changes)), "--quiet", "--rerun", "off",
           "--out", str(out)]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), out


def emulator_of(out):
    found = subprocess.run(["pgrep", "-f", f"rig-sim .*--out {out}"], capture_output=True, text=True).stdout.split()
    assert found, "no rig-sim child found"
    return int(found[0])


def signal_mid_brake(tmp_path):
    proc, out = start(tmp_path, str(BIN / "abs-hil"))
    time.sleep(BRAKING_AT_S)
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    return proc, out


def emulator_killed_mid_brake(tmp_path):
    proc, out = start(tmp_path, str(BIN / "abs-hil"))
    time.sleep(BRAKING_AT_S)
    if proc.poll() is None:
        os.kill(emulator_of(out), signal.SIGKILL)
    return proc, out


def overrun(tmp_path):
    # From the 200th controller update on, each takes 1.5 ms more: every cycle overruns.
    return start(tmp_path, sys.executable, str(ROOT / "tests/inject.py"), "slow-controller:200:1.5", "--")


def time_limit(tmp_path):
    return start(tmp_path, str(BIN / "abs-hil"), experiment__max_duration_s=2.0)


ENDINGS = {"signal": (signal_mid_brake, FaultKind.INTERRUPTED, 3),
           "overrun": (overrun, FaultKind.OVERRUN, 1),
           "timeout": (time_limit, FaultKind.TIMEOUT, 1),
           "lost link": (emulator_killed_mid_brake, FaultKind.REPLIES_LOST, 1)}


@pytest.mark.parametrize("ending", list(ENDINGS))
def test_a_run_ended_by_a_signal_an_overrun_a_timeout_or_a_lost_link_replays_byte_for_byte(tmp_path, ending):
    begin, kind, exit_code = ENDINGS[ending]
    for attempt in range(2):
        proc, out = begin(tmp_path / f"a{attempt}")
        proc.communicate(timeout=120)
        summary = json.loads((out / "summary.json").read_text())
        if summary["fault"] and summary["fault"]["kind"] == kind.value:
            break
        # Only a run that a proven external stall ended first earns a second one (counted).
        assert not attempt and counted_external_stall(f"replay: {ending}", summary), summary["result"]
    assert proc.returncode == exit_code
    summarizes_as_it_ran(out)
    replay = run_cli("abs-hil", "replay", str(out))
    assert replay.returncode == 0, replay.stdout
    assert replay.stdout.strip().endswith(f"every BrakeCommand identical to the recording, ending in the fault "
                                          f"{kind.value} as the run did")
    replayed = replay.stdout.strip().split(":")[0]  # "replayed N cycles"
    record_fault("signal" if ending == "signal" else "kill" if ending == "lost link" else "loop",
                 f"replay of a run ended by {'a SIGTERM' if ending == 'signal' else ending}",
                 "abs-hil replay: every command byte identical, the same fault",
                 f"{replayed}, every command identical; fault {kind.value} in cycle {summary['fault']['cycle']}",
                 order=20 + list(ENDINGS).index(ending))
