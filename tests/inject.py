"""Run `abs-hil` with one fault injected into its own process, for the tests of the ways out
of the loop. Everything else is what a user runs: the real CLI, bus, emulator and logger.

    python tests/inject.py FAULT -- ARGS...      (ARGS as for abs-hil: run --config ...)

FAULT, counted in BrakeCommands with Request BRAKE handed to the bus (N of them: mid-brake):
  send-error:N[:COUNT]  the next COUNT sends (default 1) after the N-th raise CanOperationError
                        ENOBUFS, as SocketCAN's send does when its queue is full
  send-dead:N           every send after the N-th raises (bus-off, the adapter gone): not even
                        the safe command can go out
  send-error-ctrl-c:N:COUNT  as send-error, and at the second refused send (inside the safe
                        stop) a Ctrl-C as a terminal sends it: SIGINT to the process group
  recv-error:N          the next recv after the N-th raises CanOperationError
  controller-error:N    the slip controller raises on its N-th update
  telemetry-error:N     the telemetry ring's push of a trace row raises at the N-th controller
                        update's row (a shared-memory segment gone, say)
  slow-controller:N:MS  from its N-th update on, each takes MS ms more (the loop overruns)
  send-held:N:COUNT     the next COUNT sends after the N-th hold the loop for HELD_S once the frame
                        is out, as a VM stall would: the reply's deadline passes before the loop
                        reads, and its own frames' echoes come in cycles late
"""

from __future__ import annotations

import os
import signal
import sys
import time

import can

import abs_hil.control.controller
import abs_hil.runtime.hil
from abs_hil.cli import main
from firmware_protocol.codec import BRAKE_COMMAND
from firmware_protocol.frames import Request

ENOBUFS = "Failed to transmit: [Errno 105] No buffer space available"
HELD_S = 0.0015  # past the reply deadline (0.8 ms) and into the next cycle


def _brakes_sent(data: bytes) -> bool:
    return len(data) == BRAKE_COMMAND.length and (data[1] >> 4) == Request.BRAKE


def wrap_bus(kind: str, after: int, count: int):
    real_open = abs_hil.runtime.hil.open_bus
    state = {"brakes": 0, "left": count}

    def open_bus(config, *args, **kwargs):
        bus = real_open(config, *args, **kwargs)
        send, recv = bus.send, bus.recv

        def faulty_send(msg, timeout=None):
            if state["brakes"] >= after and kind in ("send-error", "send-error-ctrl-c", "send-dead") and state["left"]:
                if kind != "send-dead":
                    state["left"] -= 1
                if kind == "send-error-ctrl-c" and state["left"] == count - 2:
                    os.killpg(0, signal.SIGINT)
                raise can.CanOperationError(ENOBUFS)
            if msg.arbitration_id == BRAKE_COMMAND.frame_id and _brakes_sent(bytes(msg.data)):
                state["brakes"] += 1
            sent = send(msg, timeout)
            if kind == "send-held" and state["brakes"] >= after and state["left"]:
                state["left"] -= 1
                end = time.perf_counter() + HELD_S
                while time.perf_counter() < end:
                    pass
            return sent

        def faulty_recv(timeout=None):
            if kind == "recv-error" and state["brakes"] >= after and state["left"]:
                state["left"] -= 1
                raise can.CanOperationError("Error receiving: [Errno 100] Network is down")
            return recv(timeout)

        bus.send, bus.recv = faulty_send, faulty_recv
        return bus

    abs_hil.runtime.hil.open_bus = open_bus


def wrap_controller(kind: str, after: int, extra_ms: float) -> None:
    real_update = abs_hil.control.controller.SlipController.update
    calls = {"n": 0}

    def update(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] >= after:
            if kind == "controller-error":
                raise ZeroDivisionError("float division by zero (injected)")
            end = time.perf_counter() + extra_ms / 1000
            while time.perf_counter() < end:
                pass
        return real_update(self, *args, **kwargs)

    abs_hil.control.controller.SlipController.update = update


def wrap_telemetry(after: int) -> None:
    real_update = abs_hil.control.controller.SlipController.update
    real_row = abs_hil.runtime.hil.Telemetry.row
    calls = {"n": 0}

    def update(self, *args, **kwargs):
        calls["n"] += 1
        return real_update(self, *args, **kwargs)

    def row(self, values):
        if calls["n"] >= after:
            raise OSError(9, "Bad file descriptor (injected: the trace ring's segment is gone)")
        return real_row(self, values)

    abs_hil.control.controller.SlipController.update = update
    abs_hil.runtime.hil.Telemetry.row = row


def inject(spec: str) -> None:
    kind, *numbers = spec.split(":")
    after = int(numbers[0])
    if kind in ("send-error", "send-error-ctrl-c", "recv-error", "send-held"):
        wrap_bus(kind, after, int(numbers[1]) if len(numbers) > 1 else 1)
    elif kind == "send-dead":
        wrap_bus(kind, after, 1)
    elif kind == "telemetry-error":
        wrap_telemetry(after)
    elif kind in ("controller-error", "slow-controller"):
        wrap_controller(kind, after, float(numbers[1]) if len(numbers) > 1 else 0.0)
    else:
        raise SystemExit(f"inject.py: unknown fault {kind!r}")


if __name__ == "__main__":
    split = sys.argv.index("--")
    inject(sys.argv[1])
    sys.exit(main(sys.argv[split + 1:]))
