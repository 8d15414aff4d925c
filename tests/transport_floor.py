"""The machine's own floor for a 1 kHz command and reply on the host-local bus: no product code.

Two processes on the product's bus (firmware_protocol.bus.open_bus, udp_multicast, hop limit
0): a master that every 1 ms sleeps to an absolute deadline, sends one frame and waits for
its answer until the contract's reply deadline (REPLY_DEADLINE_S), at the loop's SCHED_FIFO
priority; and an echo that answers each frame at once, at the emulator's. No codec, no
controller, no physics, no logging: what any Python HIL pays at least on this machine,
now. A machine whose bare exchange needs more at p99 than the braking cycle leaves it
(FLOOR_P99_MAX_US) cannot keep the contract whatever the product does.

Usage: python tests/transport_floor.py [seconds]: prints the figures as JSON.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import sys
import time

import can

from abs_hil.config import HilConfig
from firmware_protocol.bus import BusConfig, open_bus
from firmware_protocol.contract import FIRMWARE_REPLY_BUDGET_US, PERIOD_S, REPLY_DEADLINE_S

# The limit, from the braking cycle's budget: of the 1000 us period the loop needs its wake-up
# (40 us), compute (170 us) and publishing (50 us) after the reply, the firmware may take its
# FIRMWARE_REPLY_BUDGET_US, and 40 us are kept for the jitter between the two: 500 us for the
# exchange itself. Those three figures are the loop's in a slow spell (default runs, AMD EPYC
# VM, 2026-12-22); tests run with a floor of 541 and 578 us that day failed, with 289-481 us passed.
LOOP_AFTER_REPLY_US = 40 + 170 + 50
JITTER_MARGIN_US = 40
FLOOR_P99_MAX_US = float(PERIOD_S * 1e6 - LOOP_AFTER_REPLY_US - FIRMWARE_REPLY_BUDGET_US - JITTER_MARGIN_US)
_DEFAULTS = HilConfig()  # configs/hil.yaml's: the priorities a default run asks for
LOOP_PRIORITY, EMULATOR_PRIORITY = _DEFAULTS.realtime.sched_fifo_priority, _DEFAULTS.emulator.fifo_priority
COMMAND_ID, REPLY_ID = 0x100, 0x101


def _fifo(priority: int) -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (OSError, AttributeError):
        return False


def _echo(config: BusConfig, ready, done, out) -> None:
    _fifo(EMULATOR_PRIORITY)
    with open_bus(config) as bus:
        ready.set()
        cpu0 = time.process_time()
        wall0 = time.monotonic()
        while not done.is_set():
            msg = bus.recv(0.05)
            if msg is not None and msg.arbitration_id == COMMAND_ID:
                bus.send(can.Message(arbitration_id=REPLY_ID, data=msg.data, is_extended_id=False))
        out.put(("echo_cpu", (time.process_time() - cpu0) / (time.monotonic() - wall0)))


def _master(config: BusConfig, seconds: float, out) -> None:
    fifo = _fifo(LOOP_PRIORITY)
    rtts: list[float] = []
    with open_bus(config) as bus:
        time.sleep(0.2)
        cpu0 = time.process_time()
        start = next_t = time.monotonic()
        cycles = 0
        while next_t - start < seconds:
            next_t += PERIOD_S
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            sent = time.monotonic()
            bus.send(can.Message(arbitration_id=COMMAND_ID, data=cycles.to_bytes(8, "little"),
                                 is_extended_id=False))
            deadline = sent + REPLY_DEADLINE_S
            while (remaining := deadline - time.monotonic()) > 0:
                msg = bus.recv(remaining)
                if msg is not None and msg.arbitration_id == REPLY_ID and \
                        int.from_bytes(msg.data, "little") == cycles:
                    rtts.append(time.monotonic() - sent)
                    break
            cycles += 1
        cpu = (time.process_time() - cpu0) / (time.monotonic() - start)
    # A reply that did not come by the deadline counts as later than every one that did.
    missed = cycles - len(rtts)
    rtts = sorted(rtts) + [float("inf")] * missed

    def pct(p: float) -> float:
        return round(rtts[min(len(rtts) - 1, int(p * len(rtts)))] * 1e6, 1) if rtts else float("inf")
    out.put(("master", {"cycles": cycles, "missed": missed, "rtt_p50_us": pct(0.5),
                        "rtt_p99_us": pct(0.99), "master_cpu": round(cpu, 3), "sched_fifo": fifo}))


def measure(seconds: float, port: int) -> dict:
    """The floor's figures over `seconds` of 1 ms cycles, and whether it is under FLOOR_P99_MAX_US."""
    config = BusConfig(port=port)
    ctx = mp.get_context("spawn")
    out, ready, done = ctx.Queue(), ctx.Event(), ctx.Event()
    echo = ctx.Process(target=_echo, args=(config, ready, done, out))
    echo.start()
    ready.wait(30.0)
    master = ctx.Process(target=_master, args=(config, seconds, out))
    master.start()
    got = dict([out.get(timeout=seconds + 60.0)])
    done.set()
    got.update([out.get(timeout=30.0)])
    master.join(10.0)
    echo.join(10.0)
    figures = {**got["master"], "echo_cpu": round(got["echo_cpu"], 3), "seconds": seconds,
               "p99_max_us": FLOOR_P99_MAX_US, "at_unix_s": round(time.time(), 1)}
    figures["below_floor"] = figures["rtt_p99_us"] > FLOOR_P99_MAX_US
    return figures


def describe(f: dict) -> str:
    """The figures in words, and what they mean for the realtime tests."""
    figures = (f"this machine's bare 1 kHz exchange on the host-local bus (tests/transport_floor.py, "
               f"{f['cycles']} cycles, no product code): round trip p50 {f['rtt_p50_us']:.0f} us, p99 "
               f"{f['rtt_p99_us']:.0f} us, {f['missed']} replies after the {REPLY_DEADLINE_S * 1e6:.0f} us deadline")
    if not f["below_floor"]:
        return figures
    return (f"{figures}: its p99 is over the {FLOOR_P99_MAX_US:.0f} us that a braking cycle leaves the exchange (the "
            f"period less the loop's {LOOP_AFTER_REPLY_US} us after the reply, the firmware's "
            f"{FIRMWARE_REPLY_BUDGET_US} us and {JITTER_MARGIN_US} us of jitter), so no run here can keep the contract "
            f"whatever the product does")


if __name__ == "__main__":
    from helpers import free_port
    print(json.dumps(measure(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0, free_port()), indent=2))
