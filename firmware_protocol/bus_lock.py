"""One controller and one rig per bus on this host: each holds a lock for its bus and role.

Two runs on one host-local bus (the same channel and port) hear each other's frames: a
realtime `abs-hil identify` once took the reply of another run's emulator, whose cycle echo
and E2E counter happened to fit, and stopped on a 228 m/s speed estimate. So the controller
and the rig each hold an exclusive flock on a file named for their bus and their role while
they run, and a second one is refused before it sends anything, with the holder named. The
kernel drops a flock when its holder's last descriptor closes, a SIGKILL included: there is
no stale lock to clear. In-process buses (python-can's `virtual`, the SIL harness's) are
not shared between processes and take none.

Across hosts a lock cannot see: on a real bus the controller also stops on a BrakeCommand it
did not send (abs_hil/safety/cycle.py, FaultKind.SECOND_CONTROLLER).
"""

from __future__ import annotations

import fcntl
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import Literal

from .bus import INLINE_INTERFACE, BusConfig, BusUnavailable

Role = Literal["controller", "rig"]
LOCK_DIR = Path(tempfile.gettempdir())  # one directory for every user of the host
_UNLOCKED_INTERFACES = frozenset(("virtual", INLINE_INTERFACE))
_WHO = {"controller": "controller (abs-hil)", "rig": "rig emulator (rig-sim)"}


class BusInUse(BusUnavailable):
    """Another process of the same role holds this bus; the message names it."""


def lock_path(config: BusConfig, role: Role) -> Path:
    """The lock file of this bus and role: interface, channel and (udp_multicast, hop_limit 0) port."""
    host_local = config.interface == "udp_multicast"  # hop_limit 0: BusConfig refuses any other
    where = [config.interface, config.channel] + ([str(config.port)] if host_local else [])
    return LOCK_DIR / ("abs-hil-bus-" + re.sub(r"[^A-Za-z0-9.]+", "_", "-".join(where)) + f"-{role}.lock")


class BusLock:
    """Held from acquire() to release() (or the process's end)."""

    def __init__(self, config: BusConfig, role: Role):
        self.config, self.role = config, role
        self.path = lock_path(config, role)
        self._fd: int | None = None

    def acquire(self) -> BusLock:
        if self.config.interface in _UNLOCKED_INTERFACES:
            return self
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        except OSError as exc:
            raise BusUnavailable(f"cannot open the bus lock {self.path}: {exc.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 4096).decode(errors="replace").strip() or "a process that has not said"
            os.close(fd)
            host_local = self.config.interface == "udp_multicast"  # hop_limit 0
            hint = " or give this one another bus.port (--set bus.port=N)" if host_local else ""
            raise BusInUse(f"another {_WHO[self.role]} is on {self.config.describe()}: {holder}; two on one bus hear "
                           f"each other's frames: stop that one{hint}") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()} ({' '.join(Path(a).name if i == 0 else a for i, a in enumerate(sys.argv))})"
                 .encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # the flock goes with it; the file stays, for the next holder
            self._fd = None

    def __enter__(self) -> BusLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()
