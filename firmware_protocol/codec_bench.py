"""Benchmark of the frame codec: `python -m firmware_protocol.codec_bench` (or `make bench-codec`).

Prints the per-frame cost of the fast path (encode with E2E, and check + decode) and of
cantools for comparison: median and p99 over batches of 1000 calls.
"""

from __future__ import annotations

import gc
import itertools
import platform
import statistics
import time
from collections.abc import Callable

import cantools

from .codec import BRAKE_COMMAND, DBC_PATH, WHEEL_ENCODERS, E2ESender
from .contract import bus_load
from .e2e import COUNTER_MODULO
from .frames import BrakeCommand, Request, WheelEncoders
from .receiver import StreamReceiver

BATCH = 1000
BATCHES = 300


def per_call_us(fn: Callable[[], object]) -> tuple[float, float]:
    samples = []
    for _ in range(BATCHES):
        t0 = time.perf_counter_ns()
        for _ in range(BATCH):
            fn()
        samples.append((time.perf_counter_ns() - t0) / BATCH / 1000.0)
    samples.sort()
    return statistics.median(samples), samples[int(0.99 * len(samples)) - 1]


def main() -> None:
    sender = E2ESender(BRAKE_COMMAND)
    command = BrakeCommand(Request.BRAKE, 1234, 0.5432, 0.0)
    reply_sender = E2ESender(WHEEL_ENCODERS)
    replies = itertools.cycle([reply_sender.encode(WheelEncoders(1234, 14000, 9234, 3120))
                               for _ in range(COUNTER_MODULO)])
    reply = next(replies)
    receiver = StreamReceiver(WHEEL_ENCODERS)

    def accept() -> object:
        return receiver.accept(next(replies))

    encoded = sender.encode(command)

    def encode_decode() -> object:
        return BRAKE_COMMAND.decode(sender.encode(command))

    db = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(db, cantools.database.can.Database)  # a .dbc file loads as a CAN database
    values = {"CRC": 0, "Counter": 1, "Request": 2, "CycleCounter": 1234, "BrakeDuty": 0.5432, "DriveDuty": 0.0}
    gc.disable()
    rows = [
        ("fast encode BrakeCommand (with CRC)", per_call_us(lambda: sender.encode(command))),
        ("fast decode BrakeCommand", per_call_us(lambda: BRAKE_COMMAND.decode(encoded))),
        ("fast encode + decode, one frame", per_call_us(encode_decode)),
        ("fast receive WheelEncoders", per_call_us(accept)),
        ("cantools encode BrakeCommand", per_call_us(lambda: db.encode_message("BrakeCommand", values))),
        ("cantools decode WheelEncoders", per_call_us(lambda: db.decode_message("WheelEncoders", reply))),
    ]
    gc.enable()
    assert receiver.rejected == 0, receiver.summary()
    print(f"machine: {platform.node()} {platform.machine()} {platform.processor() or ''}, "
          f"Python {platform.python_version()}, {BATCHES} batches of {BATCH} calls")
    print(f"{'':36s} {'median us':>10s} {'p99 us':>8s}")
    for name, (median, p99) in rows:
        print(f"{name:36s} {median:10.2f} {p99:8.2f}")
    print("(receive = length + CRC + E2E sequence check + decode, as a receiver runs it)")
    print(f"worst-case bus load of the contract: {100 * bus_load(1_000_000):.1f} % at 1 Mbit/s, "
          f"{100 * bus_load(500_000):.1f} % at 500 kbit/s")


if __name__ == "__main__":
    main()
