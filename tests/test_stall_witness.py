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


def test_a_witness_held_off_its_cpu_reports_the_stall_only_for_a_loop_stall_at_the_same_time(tmp_path):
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
        seen = witnessed_stall((stopped + 0.02, resumed - 0.02), tmp_path)  # the loop's stall, inside it
        assert seen is not None and seen.startswith("the witness on CPU 0 woke")
        assert 55.0 <= float(seen.split()[-3]) < 500.0, seen
        assert witnessed_stall((stopped - 0.5, stopped - 0.1), tmp_path) is None  # one before it is not excused
        assert witnessed_stall((resumed + 0.05, time.time()), tmp_path) is None  # nor one after it
    finally:
        witness.terminate()
        witness.wait(5)
