"""`rig-sim bench`: the emulator in realtime against a 1 ms client, as a benchmark.

Starts `rig-sim` as a child process on a bus of its own, drives it through repeated
spin-up / brake / stop runs with commands on an absolute 1 ms schedule, and prints the
firmware's reply latency (RigTiming: command received -> reply queued, by the
firmware's clock; the last reply of every 10 ms window, and the window's maximum), the
client's round trip, the emulator's clock drift against the host clock (from
RigStatus.FirmwareTime) and its CPU use.
"""

from __future__ import annotations

import json
import os
import platform
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

import can

from firmware_protocol.bus import BusConfig, open_bus
from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS, RIG_TIMING, WHEEL_ENCODERS, E2ESender
from firmware_protocol.contract import (
    CYCLE_COUNTER_MODULO,
    FIRMWARE_REPLY_BUDGET_US,
    FIRMWARE_TIME_MODULO_MS,
    PERIOD_S,
    REPLY_DEADLINE_S,
)
from firmware_protocol.frames import BrakeCommand, FirmwareState, Request
from firmware_protocol.process import start_ready
from firmware_protocol.run_files import EMULATOR_JSON

from .config import FIRMWARE_DEFAULT
from .exitcodes import EXIT_OK

SPIN_S = 150e-6  # the client sleeps until this long before a deadline, then spins: on time, to time the emulator


def percentile(sorted_values: list[float], q: float) -> float:
    return sorted_values[min(len(sorted_values) - 1, int(q * len(sorted_values)))]


def run(duration_s: float, port: int, firmware: str = FIRMWARE_DEFAULT) -> dict:
    out = Path(tempfile.mkdtemp(prefix="rig-sim-bench-"))
    child = start_ready([sys.executable, "-m", "rig_sim.cli", "--port", str(port), "--out", str(out),
                         "--firmware", firmware], stderr=None)
    bus = open_bus(BusConfig(port=port))
    sender = E2ESender(BRAKE_COMMAND)
    reply_delays, round_trips, fw_clock = [], [], []
    reply_delay_max = 0
    state = FirmwareState.IDLE
    clock = time.monotonic
    t0 = clock() + 0.01
    k = 0
    try:
        while True:
            deadline = t0 + k * PERIOD_S
            if deadline - t0 > duration_s:
                break
            while (remaining := deadline - clock()) > 0:
                if remaining > SPIN_S:
                    time.sleep(remaining - SPIN_S)
            request = {FirmwareState.IDLE: Request.SPIN_UP, FirmwareState.SPIN_UP: Request.SPIN_UP,
                       FirmwareState.STOPPED: Request.RESET,
                       FirmwareState.SAFE: Request.RESET}.get(state, Request.BRAKE)
            brake = 0.6 if request is Request.BRAKE else 0.0
            drive = 1.0 if request is Request.SPIN_UP else 0.0
            data = sender.encode(BrakeCommand(request, k % CYCLE_COUNTER_MODULO, brake, drive))
            sent = clock()
            bus.send(can.Message(arbitration_id=BRAKE_COMMAND.frame_id, data=data, is_extended_id=False))
            reply_by = deadline + REPLY_DEADLINE_S
            while (msg := bus.recv(max(reply_by - clock(), 0.0))) is not None:
                if msg.arbitration_id == WHEEL_ENCODERS.frame_id:
                    reply = WHEEL_ENCODERS.decode(bytes(msg.data))
                    if reply.cycle_echo == k % CYCLE_COUNTER_MODULO:
                        round_trips.append(clock() - sent)
                        break
                elif msg.arbitration_id == RIG_TIMING.frame_id:
                    timing = RIG_TIMING.decode(bytes(msg.data))
                    reply_delays.append(timing.reply_delay_last_us)
                    reply_delay_max = max(reply_delay_max, timing.reply_delay_max_us)
                elif msg.arbitration_id == RIG_STATUS.frame_id:
                    status = RIG_STATUS.decode(bytes(msg.data))
                    state = status.state
                    fw_clock.append((clock(), status.firmware_time_ms))
            k += 1
    finally:
        bus.shutdown()
        child.send_signal(signal.SIGTERM)
        child.wait(10)
    emulator = json.loads((out / EMULATOR_JSON).read_text())
    drift_ms = _drift_ms(fw_clock)
    reply_delays.sort()
    round_trips.sort()
    return {
        "commands": k, "replies": len(round_trips),
        "reply_delay_us": {"p50": percentile(reply_delays, 0.5), "p99": percentile(reply_delays, 0.99),
                           "max": reply_delay_max},
        "round_trip_us": {"p50": 1e6 * percentile(round_trips, 0.5), "p99": 1e6 * percentile(round_trips, 0.99)},
        "drift_ms": drift_ms, "emulator_cpu_share": emulator["cpu_s"] / emulator["wall_s"],
        "late_ticks": emulator["late_ticks"], "ticks": emulator["ticks"],
        "replies_sent": emulator["replies"], "replies_over_budget": emulator["replies_over_budget"],
    }


def _drift_ms(samples: list[tuple[float, int]]) -> float:
    """Change of (firmware time - host time) from the run's first second to its last.

    Medians over a second each, so a status frame that waited in a socket buffer does
    not count as drift.
    """
    if len(samples) < 2:
        return float("nan")
    offsets, total, prev = [], 0, samples[0][1]
    for host, fw in samples:
        total += (fw - prev) % FIRMWARE_TIME_MODULO_MS
        prev = fw
        offsets.append((host, total - 1000.0 * (host - samples[0][0])))
    first = sorted(o for h, o in offsets if h - offsets[0][0] <= 1.0)
    last = sorted(o for h, o in offsets if offsets[-1][0] - h <= 1.0)
    return last[len(last) // 2] - first[len(first) // 2]


def main(duration_s: float, firmwares: tuple[str, ...] = (FIRMWARE_DEFAULT,)) -> int:
    """One run per firmware, in the order given (c,python,c,python interleaves an A/B)."""
    port = 45000 + os.getpid() % 1000
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}")
    shares: dict[str, list[float]] = {}
    for firmware in firmwares:
        r = run(duration_s, port, firmware)
        shares.setdefault(firmware, []).append(r["emulator_cpu_share"])
        _print(r, duration_s, firmware)
    if len(shares) > 1:
        print("emulator CPU by firmware (median of its runs): " + ", ".join(
            f"{f} {100 * statistics.median(v):.1f} % ({len(v)} runs: {', '.join(f'{100 * x:.1f}' for x in v)})"
            for f, v in shares.items()))
    return EXIT_OK


def _print(r: dict, duration_s: float, firmware: str) -> None:
    print(f"realtime emulator, {firmware} firmware, {duration_s:g} s, {r['commands']} commands, "
          f"{r['replies']} replies in time")
    d, rt = r["reply_delay_us"], r["round_trip_us"]
    print(f"firmware reply latency (RigTiming): p50 {d['p50']} us, p99 {d['p99']} us, max {d['max']} us; "
          f"{r['replies_over_budget']} of {r['replies_sent']} replies over the {FIRMWARE_REPLY_BUDGET_US} us budget")
    print(f"client round trip: p50 {rt['p50']:.0f} us, p99 {rt['p99']:.0f} us")
    print(f"emulator clock drift vs host over the run: {r['drift_ms']:+.1f} ms "
          f"(status frames carry whole ms); late ticks {r['late_ticks']} of {r['ticks']}")
    print(f"emulator CPU: {100 * r['emulator_cpu_share']:.1f} % of one core")
