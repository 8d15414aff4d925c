"""Real-time setup of a process (SCHED_FIFO, affinity, mlockall, timer slack, gc), for
the controller's loop and the emulator alike: each item opt-in, each outcome reported."""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import os
import platform
import struct
from collections.abc import Callable
from dataclasses import dataclass

from .yamlconfig import check_range

_PR_SET_TIMERSLACK = 29
_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4


@dataclass(frozen=True)
class RealtimeConfig:
    """Each item best effort: what cannot be set is reported, and fatal only with `require`."""
    # 1..99 for SCHED_FIFO; 0 leaves normal scheduling. 50: a fifth of the missed cycles of
    # normal priority, for a little CPU, and a live viewer beside the run no longer takes
    # its cycles (docs/results.md, the loop's default priority). Without root, CAP_SYS_NICE
    # or an rtprio limit it is reported NOT set and the run goes on at normal priority.
    sched_fifo_priority: int = 50
    cpu: int | None = None            # pin the loop to this CPU
    mlockall: bool = False            # lock all pages in RAM (no page faults in the loop)
    freeze_gc: bool = True            # gc.freeze() after start-up, no collection inside the loop
    timer_slack_ns: int | None = 1000 # PR_SET_TIMERSLACK for this thread (default is 50 us)
    # PM QoS: keep every CPU out of idle states slower to leave than this while the process
    # runs (what cyclictest does by default): 0 halves the wake-up p99 here (docs/results.md,
    # abs-hil bench). None: untouched.
    cpu_dma_latency_us: int | None = 0
    # EEVDF slice request (Linux >= 6.12, any user): with a short slice a waking task
    # preempts the one running instead of waiting out its slice (the kernel's default,
    # 0.75 ms x (1 + log2 CPUs)); it halved the loop's missed cycles at normal priority
    # (docs/results.md, abs-hil bench). None: untouched.
    slice_us: int | None = 100
    # Sleep until this long before a deadline, then spin. Off: the spin buys a wake-up p99
    # the loop does not need (its reply is due 0.8 ms after the wake-up) for a large share
    # of a core (docs/results.md, the loop's default priority).
    spin_s: float = 0.0
    require: bool = False             # fail instead of running without what was asked

    def __post_init__(self) -> None:
        check_range("sched_fifo_priority", self.sched_fifo_priority, 0, 99)
        if self.cpu is not None:
            check_range("cpu", self.cpu, 0, 1023)
        if self.timer_slack_ns is not None:
            check_range("timer_slack_ns", self.timer_slack_ns, 1, 50_000_000)
        if self.cpu_dma_latency_us is not None:
            check_range("cpu_dma_latency_us", self.cpu_dma_latency_us, 0, 2_000_000_000)
        if self.slice_us is not None:
            check_range("slice_us", self.slice_us, 100, 100_000)
        check_range("spin_s", self.spin_s, 0.0, 0.001)


class RealtimeSetupError(RuntimeError):
    pass


def apply(config: RealtimeConfig) -> list[str]:
    """Set what the config asks for; return one line per item saying what happened."""
    report, failed = [], []

    def attempt(what: str, action: Callable[[], object]) -> None:
        try:
            action()
            report.append(f"{what}: set")
        except (OSError, AttributeError, ValueError) as exc:
            reason = getattr(exc, "strerror", None) or str(exc)
            report.append(f"{what}: NOT set ({reason})")
            failed.append(what)

    if config.sched_fifo_priority:
        attempt(f"SCHED_FIFO priority {config.sched_fifo_priority}",
                lambda: os.sched_setscheduler(0, os.SCHED_FIFO | _RESET_ON_FORK,
                                              os.sched_param(config.sched_fifo_priority)))
    if (cpu := config.cpu) is not None:
        attempt(f"CPU affinity {{{cpu}}}", lambda: os.sched_setaffinity(0, {cpu}))
    if config.mlockall:
        attempt("mlockall", _mlockall)
    if (slack_ns := config.timer_slack_ns) is not None:
        attempt(f"timer slack {slack_ns} ns", lambda: _prctl(_PR_SET_TIMERSLACK, slack_ns))
    if (slice_us := config.slice_us) is not None and not under_fifo():  # SCHED_FIFO has no slice
        attempt(f"scheduler slice {slice_us} us", lambda: _set_slice(slice_us))
    if (latency_us := config.cpu_dma_latency_us) is not None:
        attempt(f"cpu_dma_latency {latency_us} us", lambda: _hold_dma_latency(latency_us))
    if config.freeze_gc:
        gc.collect()
        gc.freeze()
        report.append("gc: frozen after start-up, disabled in the loop")
    if failed and config.require:
        raise RealtimeSetupError(f"real-time setup required but not possible: {', '.join(failed)} "
                                 "(run as root or with CAP_SYS_NICE / CAP_IPC_LOCK, or set realtime.require: false)")
    return report


def release(config: RealtimeConfig) -> None:
    """After the loop: undo what would weigh on the process's later work (the summary, a
    next run). Locked memory above all: with MCL_FUTURE every page the summary touches stays
    locked, and where the kernel has no MCL_ONFAULT every later mapping is populated at
    once (Arrow's reserved arenas had a run killed for memory in a 1 GB SocketCAN guest). And SCHED_FIFO:
    writing a run's files at FIFO priority held normal-priority processes off a CPU."""
    if config.sched_fifo_priority and under_fifo():
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    if config.mlockall:
        _libc().munlockall()
    if config.freeze_gc:
        gc.unfreeze()


# Only the thread that asks runs SCHED_FIFO; the threads and processes it starts later do
# not. A library's helper threads would inherit the policy: Rerun's encoder and writer
# threads in the emulator, at FIFO 1, held the normal-priority loop off both cores for up to
# 100 ms, and the firmware's watchdog tripped.
_RESET_ON_FORK = getattr(os, "SCHED_RESET_ON_FORK", 0)


def under_fifo() -> bool:
    """This thread runs SCHED_FIFO (False where the OS has no such policy: not Linux)."""
    getter = getattr(os, "sched_getscheduler", None)
    return getter is not None and getter(0) & ~_RESET_ON_FORK == os.SCHED_FIFO


_dma_latency_request = None  # the open request; the kernel drops it when the process ends


def _hold_dma_latency(us: int) -> None:
    global _dma_latency_request
    request = open("/dev/cpu_dma_latency", "wb", buffering=0)
    request.write(us.to_bytes(4, "little", signed=True))
    if _dma_latency_request is not None:
        _dma_latency_request.close()
    _dma_latency_request = request


_SYS_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274}
_SCHED_ATTR = struct.Struct("IIQiIQQQII")  # struct sched_attr, version 1 (56 bytes)


def _set_slice(us: int) -> None:
    """SCHED_OTHER with a requested slice: sched_attr.sched_runtime, in ns."""
    number = _SYS_SCHED_SETATTR.get(platform.machine())
    if number is None:
        raise OSError(errno.ENOSYS, f"sched_setattr is not known on {platform.machine()}")
    attr = ctypes.create_string_buffer(_SCHED_ATTR.pack(_SCHED_ATTR.size, os.SCHED_OTHER, 0, 0, 0,
                                                        us * 1000, 0, 0, 0, 0))
    libc = _libc()
    if libc.syscall(number, 0, attr, 0) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))
    back = ctypes.create_string_buffer(_SCHED_ATTR.size)
    if libc.syscall(number + 1, 0, back, _SCHED_ATTR.size, 0) != 0 or _SCHED_ATTR.unpack(back.raw)[5] != us * 1000:
        raise OSError(errno.ENOTSUP, "this kernel has no slice requests (Linux 6.12 or later)")


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _mlockall() -> None:
    # MCL_ONFAULT (Linux >= 4.4): lock each page when it is first touched. Without it every
    # mapping is populated at once, reserved arenas too: in a process that had already used
    # Arrow (a previous run's summary) mlockall took 2.6 s and 1.3 GB here, while the
    # emulator's frames piled up unread and the run faulted at its start.
    libc = _libc()
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) == 0:
        return
    if ctypes.get_errno() == errno.EINVAL and libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
        return  # a kernel without MCL_ONFAULT
    err = ctypes.get_errno()
    raise OSError(err, os.strerror(err))


def _prctl(option: int, value: int) -> None:
    if _libc().prctl(option, ctypes.c_ulong(value), 0, 0, 0) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))
