"""The machine's own stall witness: a tiny sleeper at SCHED_FIFO 99 pinned to one CPU.

Nothing a test or the product runs can hold it off its CPU for milliseconds (the product
runs at SCHED_FIFO 50 at most), so when it wakes WITNESS_LATE_S late, the machine itself
stopped that CPU (a VM stall). It appends one line per such wake to its file: the wall
time it woke, how late, and the CPU. Usage: stall_witness.py CPU FILE.
"""

import os
import sys
import time

PERIOD_S = 0.002        # fine enough for stalls of 20 ms and more, about 1 % of a core
WITNESS_LATE_S = 0.010


def main(cpu: int, path: str) -> None:
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(99))  # PermissionError: no witness
    with open(path, "a", buffering=1) as out:
        deadline = time.monotonic()
        while True:
            deadline += PERIOD_S
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            late = time.monotonic() - deadline
            if late > WITNESS_LATE_S:
                out.write(f"{time.time():.3f} {late * 1000:.1f} {cpu}\n")
                deadline = time.monotonic()


if __name__ == "__main__":
    try:
        main(int(sys.argv[1]), sys.argv[2])
    except PermissionError:
        sys.exit("stall_witness: SCHED_FIFO 99 not permitted, no witness")
    except KeyboardInterrupt:
        pass
