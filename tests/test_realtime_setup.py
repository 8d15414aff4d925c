"""The real-time setup items: each one tried, each outcome reported in a line, none fatal
unless `require` says so."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from firmware_protocol.realtime import RealtimeConfig

from helpers import RigSimProcess, fifo_allowed


def apply_in_child(config_args: str) -> list[str]:
    """apply() changes the process it runs in: run it in a child of its own."""
    code = ("from firmware_protocol.realtime import RealtimeConfig, apply\n"
            f"print('\\n'.join(apply(RealtimeConfig({config_args}))))")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.splitlines()


def test_the_default_setup_asks_for_fifo_50_and_reports_pm_qos_and_the_gc():
    lines = apply_in_child("")
    fifo_set = lines[0] == "SCHED_FIFO priority 50: set"
    slice_ = ["scheduler slice 100 us"] if not fifo_set else []  # refused FIFO: normal priority, with a slice
    assert [line.split(":")[0] for line in lines] == ["SCHED_FIFO priority 50", "timer slack 1000 ns", *slice_,
                                                       "cpu_dma_latency 0 us", "gc"]
    assert all(line.endswith(": set") or ": NOT set (" in line or line.startswith("gc:") for line in lines)


def test_at_normal_priority_the_setup_reports_slice_and_pm_qos_and_the_gc():
    lines = apply_in_child("sched_fifo_priority=0")
    assert [line.split(":")[0] for line in lines] == ["timer slack 1000 ns", "scheduler slice 100 us",
                                                       "cpu_dma_latency 0 us", "gc"]


KERNEL = tuple(int(part) for part in os.uname().release.split("-")[0].split(".")[:2])


@pytest.mark.skipif(KERNEL < (6, 12) or os.uname().machine != "x86_64",
                    reason="slice requests need Linux 6.12 or later; the read-back uses x86_64's syscall number")
def test_a_slice_request_is_what_the_kernel_then_reports():
    code = ("import ctypes, struct\n"
            "from firmware_protocol.realtime import RealtimeConfig, apply\n"
            "apply(RealtimeConfig(sched_fifo_priority=0, slice_us=250, freeze_gc=False, cpu_dma_latency_us=None,\n"
            "                     timer_slack_ns=None))\n"
            "buf = ctypes.create_string_buffer(56)\n"
            "ctypes.CDLL(None).syscall(315, 0, buf, 56, 0)\n"
            "print(struct.unpack('IIQiIQQQII', buf.raw)[5])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert int(out) == 250_000


def test_under_sched_fifo_no_slice_is_asked():
    lines = apply_in_child("sched_fifo_priority=1, require=False")
    fifo_set = lines[0] == "SCHED_FIFO priority 1: set"
    assert any(line.startswith("scheduler slice") for line in lines) is not fifo_set


@pytest.mark.parametrize("field, value", [("slice_us", 50), ("cpu_dma_latency_us", -1), ("spin_s", 0.01)])
def test_an_out_of_range_item_is_refused(field, value):
    with pytest.raises(ValueError, match=field):
        RealtimeConfig(**{field: value})


def test_after_the_loop_memory_is_unlocked_and_the_gc_unfrozen():
    # With MCL_FUTURE still set, the summary's libraries were locked and populated whole:
    # the run was killed for memory in a 1 GB SocketCAN guest.
    code = ("import gc\n"
            "from firmware_protocol.realtime import RealtimeConfig, apply, release\n"
            "cfg = RealtimeConfig(mlockall=True)\n"
            "lines = apply(cfg)\n"
            "locked = lambda: int(next(l for l in open('/proc/self/status') if l.startswith('VmLck')).split()[1])\n"
            "print('mlockall: set' in lines, locked() > 0, gc.get_freeze_count() > 0)\n"
            "release(cfg)\n"
            "print(locked(), gc.get_freeze_count())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    if out[0].split()[0] == "False":
        pytest.skip("mlockall is not allowed here (needs root or CAP_IPC_LOCK)")
    assert out[0] == "True True True"
    assert out[1] == "0 0"


def test_locking_memory_after_arrow_was_used_locks_what_is_touched_not_its_reserved_arenas(tmp_path):
    # Before MCL_ONFAULT: 2.6 s and 1.3 GB in a bench's second run, whose emulator's frames
    # meanwhile overflowed the socket and the run faulted at its start.
    # The peak is the process's own (VmHWM of its address space): getrusage's ru_maxrss
    # carries over an exec, and a child started by vfork (as subprocess does) reports the
    # test process's own peak, 400 MB late in a full `make test`.
    code = ("import sys\n"
            "from abs_hil.records.trace import read_csv\n"
            "from firmware_protocol.realtime import RealtimeConfig, apply\n"
            "read_csv(sys.argv[1]); read_csv(sys.argv[1])\n"
            "lines = apply(RealtimeConfig(mlockall=True))\n"
            "hwm = next(int(line.split()[1]) for line in open('/proc/self/status') if line.startswith('VmHWM:'))\n"
            "print('mlockall: set' in lines, hwm // 1024)\n")
    trace = tmp_path / "trace.csv"
    trace.write_text("k,t_s,slip_est\n" + "".join(f"{k},{k / 1000},{k % 7 / 70}\n" for k in range(9000)))
    out = subprocess.run([sys.executable, "-c", code, str(trace)], capture_output=True, text=True,
                         check=True).stdout.split()
    if out[0] == "False":
        pytest.skip("mlockall is not allowed here (needs root or CAP_IPC_LOCK)")
    assert int(out[1]) < 400, f"peak RSS {out[1]} MB after mlockall"


def is_fifo(tid: int) -> bool:
    return os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO


@pytest.mark.skipif(not fifo_allowed(1),
                    reason="SCHED_FIFO is not permitted to this user (root, CAP_SYS_NICE or rtprio)")
def test_under_sched_fifo_only_the_firmware_loop_is_real_time_not_its_start_up_nor_reruns_threads(tmp_path):
    """An emulator at FIFO 1 that logs its truth to Rerun. Rerun's encoder and writer threads,
    had they inherited FIFO 1, and its start-up (imports, Rerun's sinks), had it run at FIFO 1,
    would hold a normal-priority loop off its CPU; so would the writing of its files. They run
    in the live-truth process, started before the firmware loop takes FIFO, and niced."""
    import psutil
    with RigSimProcess("--fifo", "1", "--rerun-recording-id", "test", out=tmp_path) as rig:
        end = time.monotonic() + 5.0
        while not is_fifo(rig.proc.pid) and time.monotonic() < end:  # the loop starts just after READY
            time.sleep(0.01)
        threads = {}
        for pid in (rig.proc.pid, *(c.pid for c in psutil.Process(rig.proc.pid).children())):
            for t in Path(f"/proc/{pid}/task").iterdir():
                threads[int(t.name)] = (pid, (t / "comm").read_text().strip())
        sender = [pid for pid, name in threads.values() if name == "RecordingStream"]
        assert sender and {"RecordingStream", "file_writer"} <= {n for _, n in threads.values()}, threads
        assert sender[0] != rig.proc.pid and psutil.Process(sender[0]).nice() == 10  # Rerun: in its own process
        assert [tid for tid in threads if is_fifo(tid)] == [rig.proc.pid], threads
        rig.stop()


def test_after_the_loop_the_thread_is_back_at_normal_priority():
    code = ("import os\n"
            "from firmware_protocol.realtime import RealtimeConfig, apply, release\n"
            "cfg = RealtimeConfig(sched_fifo_priority=1)\n"
            "print(apply(cfg)[0])\n"
            "release(cfg)\n"
            "print(os.sched_getscheduler(0) == os.SCHED_OTHER)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    if out[0] != "SCHED_FIFO priority 1: set":
        pytest.skip(f"SCHED_FIFO is not permitted to this user: {out[0]}")
    assert out[1] == "True"
