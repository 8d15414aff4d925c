"""The machine's stall witness (tests/stall_witness.py), which tells the suite that a run
was ended by the machine: it sees a stop of its CPU, and excuses only a loop stall at the
same time."""

import os
import signal
import subprocess
import sys
import time

import pytest

from helpers import ROOT, witnessed_stall


def test_a_witness_held_off_its_cpu_excuses_only_a_fault_whose_window_holds_a_long_enough_stall(tmp_path):
    witness = subprocess.Popen([sys.executable, str(ROOT / "tests/stall_witness.py"), "0", str(tmp_path / "cpu0.txt")],
                               stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(0.3)
        if witness.poll() is not None:
            pytest.skip(f"this machine does not permit SCHED_FIFO 99: {witness.stderr.read().strip()}")
        stopped = time.time()
        os.kill(witness.pid, signal.SIGSTOP)  # what a VM stall does to everything on a CPU
        time.sleep(0.06)
        os.kill(witness.pid, signal.SIGCONT)
        resumed = time.time()
        time.sleep(0.1)
        window = (stopped - 0.03, resumed + 0.01)  # a fault's window, the stall inside it
        seen = witnessed_stall(window, 41.0, tmp_path)
        assert seen is not None and seen.startswith("the witness on CPU 0 was held off it")
        assert 55.0 <= float(seen.split()[-2]) < 500.0, seen
        assert witnessed_stall(window, 100.0, tmp_path) is None  # shorter than that fault's give-up
        assert witnessed_stall((stopped + 0.02, resumed + 0.01), 41.0, tmp_path) is not None  # overlapping it
        assert witnessed_stall((resumed + 0.05, time.time()), 41.0, tmp_path) is None  # a window after it
        assert witnessed_stall((stopped - 0.5, stopped - 0.1), 41.0, tmp_path) is None  # one before it
    finally:
        witness.terminate()
        witness.wait(5)


def test_the_machine_is_blamed_only_for_a_fault_a_stall_can_cause_and_on_a_long_enough_stall():
    from helpers import machine_evidence
    held = {"a_stall_can_cause_it": True, "fault": "firmware_safe", "give_up_ms": 50.0, "window_unix_s": None,
            "loop_held_up_ms": 63.0, "loop_held_up_long_enough": True}
    assert "held off its CPU 63.0 ms, in the 50 ms before the firmware_safe fault" in machine_evidence(
        {"machine_stall": held})
    assert machine_evidence({"machine_stall": {**held, "loop_held_up_ms": 21.0, "loop_held_up_long_enough": False}}) \
        is None  # 21 ms held up, no witness: a 50 ms watchdog is not the machine's
    assert machine_evidence({"machine_stall": {"fault": "overrun", "a_stall_can_cause_it": False}}) is None
    assert machine_evidence({"machine_stall": None}) is None and machine_evidence({}) is None


def _floor(p99_us: float) -> dict:
    """A figure as tests/transport_floor.py measures it (the limit its own)."""
    from transport_floor import FLOOR_P99_MAX_US
    return {"rtt_p99_us": p99_us, "rtt_p50_us": 200.0, "missed": 0 if p99_us < 800 else 40, "cycles": 3000,
            "p99_max_us": FLOOR_P99_MAX_US, "below_floor": p99_us > FLOOR_P99_MAX_US}


@pytest.mark.parametrize("case", ["overrun", "fast floor", "slow then fast", "stays slow"])
def test_a_run_is_excused_by_the_floor_after_it_only_when_a_stall_can_cause_its_fault_and_the_floor_is_over(
        case, monkeypatch):
    import floor_gate

    import helpers
    ended = {"result": "FAULT: no usable WheelEncoders reply for 41 cycles in a row",
             "machine_stall": {"a_stall_can_cause_it": case != "overrun", "loop_held_up_long_enough": False,
                               "give_up_ms": 41.0, "window_unix_s": [0.0, 0.05]}}  # no witness saw 1970
    figures = iter({"overrun": [], "fast floor": [300.0], "slow then fast": [900.0, 700.0, 300.0],
                    "stays slow": [900.0] * 4}[case])
    measured = []
    monkeypatch.setattr(floor_gate, "measure_now", lambda: measured.append(1) or _floor(next(figures)))
    monkeypatch.setattr(helpers, "FLOOR_EXCUSED_RUNS", [])
    monkeypatch.setattr(floor_gate, "SKIPS", [])
    runs = []

    def start():
        runs.append(1)
        return None, ended if len(runs) == 1 else {"result": "STOPPED"}
    if case == "stays slow":
        with pytest.raises(pytest.skip.Exception, match="the floor stayed over the limit, 4 measurements"):
            helpers.realtime_run("a run", start)
        assert len(runs) == 1 and len(floor_gate.SKIPS) == 1 and len(helpers.FLOOR_EXCUSED_RUNS) == 1
        return
    _, summary = helpers.realtime_run("a run", start)
    excused = case == "slow then fast"
    assert summary["result"] == ("STOPPED" if excused else ended["result"])
    assert len(runs) == 1 + excused and len(measured) == {"overrun": 0, "fast floor": 1, "slow then fast": 3}[case]
    assert len(helpers.FLOOR_EXCUSED_RUNS) == excused and floor_gate.SKIPS == []
    if excused:
        assert "had p99 900 us, over the 500 us limit, 40 replies after the deadline" in helpers.FLOOR_EXCUSED_RUNS[0]
