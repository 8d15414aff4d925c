"""The firmware core's cost: `python -m rig_sim.firmware_bench [--calls N] [--repeats R]`.

Prints, per tick with one command (a braking stream: RigStatus every 10th tick):
the C core on its own (tests/c/bench_core.c, -O2, native: what a board's CPU does, on
x86-64), and both cores as rig-sim calls them (through FirmwareCore's interface from
Python: ctypes for C). Medians of R repeats, with the machine and the commit.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from firmware_protocol.codec import BRAKE_COMMAND, E2ESender
from firmware_protocol.contract import RIG_DUTY_CLAMP
from firmware_protocol.frames import BrakeCommand, Request

from .cbuild import compiler
from .config import EmulatorConfig, RigConfig
from .exitcodes import EXIT_OK
from .firmware_c import INCLUDE_DIRS, ROOT, SOURCES, CFirmwareCore
from .firmware_core import FirmwareCore

LIMITS = EmulatorConfig(rig=RigConfig(duty_clamp=RIG_DUTY_CLAMP)).limits()  # the emulator's, a real rig's clamp


def through_python(core_type: type, calls: int) -> float:
    """µs per tick + command, called from Python."""
    core = core_type(LIMITS)
    tx = E2ESender(BRAKE_COMMAND)
    cmds = [tx.encode(BrakeCommand(Request.BRAKE, k % 4096, 0.5, 0.0)) for k in range(1, calls + 1)]
    tick, on_frame = core.tick, core.on_frame
    t0 = time.perf_counter()
    for k in range(1, calls + 1):
        road = k * 100
        tick(k * 1000, road, road)
        on_frame(0x100, cmds[k - 1], k * 1000 + 300, road, road)
    return (time.perf_counter() - t0) / calls * 1e6


def native(calls: int, repeats: int) -> list[float]:
    cc = compiler()
    if cc is None:
        return []
    with tempfile.TemporaryDirectory() as tmp:
        exe = Path(tmp) / "bench_core"
        subprocess.run([cc, "-std=c11", "-O2", *(f"-I{d}" for d in INCLUDE_DIRS), "-o", str(exe),
                        str(ROOT / "tests/c/bench_core.c"), *map(str, SOURCES)], check=True)
        limits = [str(v) for v in dataclasses.astuple(LIMITS)]
        return [float(subprocess.run([str(exe), str(calls * 20), *limits], capture_output=True, text=True, check=True)
                      .stdout.split()[0]) / 1000 for _ in range(repeats)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rig_sim.firmware_bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--calls", type=int, default=20000, help="ticks (each with a command) per repeat")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout
    print(f"machine: {platform.machine()}, {platform.processor() or '?'}, Python {platform.python_version()}, "
          f"commit {commit.strip() or '?'}, {time.strftime('%Y-%m-%d')}")
    alone = native(args.calls, args.repeats)
    if alone:
        print(f"C core alone (native, -O2): {statistics.median(alone):.3f} us per tick + command "
              f"(median of {args.repeats} x {args.calls * 20})")
    for name, core_type in (("C core", CFirmwareCore), ("Python core", FirmwareCore)):
        runs = [through_python(core_type, args.calls) for _ in range(args.repeats)]
        print(f"{name} as rig-sim calls it: {statistics.median(runs):.2f} us per tick + command "
              f"(median of {args.repeats} x {args.calls}; min {min(runs):.2f}, max {max(runs):.2f})")
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
