"""The soak's sampler process: every process's memory, open files and shared memory, once a second.

`python -m abs_hil.series.sampler PARENT_PID samples.csv`, started by `abs-hil soak`. It reads
/proc through psutil for the parent (the loop's process) and all its children (each run's
rig-sim and logger), at nice 10 so that it takes no CPU from them, and stops when the
parent is gone. A file `current_run` beside samples.csv names the run under way.
It counts only the rings of the processes it has seen: a ring is named for the process that
made it, and a ring left by some other program (or an earlier, killed one) is not the soak's.
"""

from __future__ import annotations

import csv
import os
import sys
import time
from pathlib import Path

import psutil

from firmware_protocol.rings import ring_creator  # every ring: the telemetry's and the live truth's

SAMPLE_EVERY_S = 1.0
SAMPLE_COLUMNS = ("t_s", "run", "role", "pid", "rss_mb", "fds", "shm_segments")


def _role(proc: psutil.Process) -> str:
    cmd = " ".join(proc.cmdline())
    if "abs_hil.runtime.logger" in cmd:
        return "logger"
    if "rig-sim" in cmd or "rig_sim" in cmd:
        return "emulator"
    return "other"


def sample_forever(parent_pid: int, out: str) -> None:
    """The sampler process: one row per process per second until the parent is gone."""
    import psutil
    os.nice(10)
    parent = psutil.Process(parent_pid)
    marker = Path(out).with_name("current_run")
    t0 = time.monotonic()
    seen = {parent_pid}
    with open(out, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(SAMPLE_COLUMNS)
        while parent.is_running() and psutil.pid_exists(parent_pid):
            try:
                run = marker.read_text().strip() if marker.exists() else ""
                children = parent.children(recursive=True)
                seen.update(c.pid for c in children)
                shm = sum(ring_creator(n) in seen for n in os.listdir("/dev/shm"))
                for proc, role in ((parent, "loop"), *((c, None) for c in children)):
                    try:
                        with proc.oneshot():
                            writer.writerow((round(time.monotonic() - t0, 3), run, role or _role(proc), proc.pid,
                                             round(proc.memory_info().rss / 2**20, 2), proc.num_fds(), shm))
                    except psutil.Error:
                        continue  # a child that ended between listing and reading
                fh.flush()
            except psutil.Error:
                break
            time.sleep(SAMPLE_EVERY_S)


if __name__ == "__main__":
    sample_forever(int(sys.argv[1]), sys.argv[2])
