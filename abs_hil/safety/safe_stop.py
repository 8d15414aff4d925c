"""The way out when the loop itself fails: the safe command, sent by a path that needs
nothing of the loop but its bus and its counters.

An exception anywhere in a cycle (the bus, the codec, the controller, telemetry) would
otherwise leave the last command in force until the firmware's watchdog, 50 ms on. So the
loop's caller sends the safe command here, SAFE_COMMAND_CYCLES times, one a period:

- each frame is the one constant command encoded with counters taken modulo their wraps,
  so building it cannot fail (a test encodes every pair of counters);
- the cycle counter goes on from the cycle in progress (the firmware takes any step of
  1..COMMAND_MAX_STEP); the E2E counter from the loop's sender, advanced only for a frame
  the bus took, so that frames refused by the bus do not count against E2EMaxDeltaCounter;
- a send that fails is retried in the next period, until the firmware's watchdog has
  certainly acted by itself; what went out and the first error are reported.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import can

from abs_hil.safety.cycle import SAFE_COMMAND, SAFE_COMMAND_CYCLES
from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS
from firmware_protocol.contract import CYCLE_COUNTER_MODULO, PERIOD_S, WATCHDOG_TIMEOUT_S
from firmware_protocol.e2e import COUNTER_MODULO

# Retried for this long: by then the firmware's watchdog has taken the rig to SAFE by itself
# (it counts from the last command it took, before the error) and reported it in RigStatus.
SAFE_SEND_WINDOW_S = WATCHDOG_TIMEOUT_S + 2 * RIG_STATUS.cycle_time_s


@dataclass(frozen=True)
class SafeStop:
    """What the safe stop achieved: `sent` of SAFE_COMMAND_CYCLES went out."""
    sent: int
    attempts: int
    first_error: str | None

    def as_dict(self) -> dict:
        return {"safe_commands_sent": self.sent, "attempts": self.attempts, "first_send_error": self.first_error}


def safe_frame(cycle_counter: int, e2e_counter: int) -> bytes:
    """The safe command's 8 bytes for any pair of counters (each taken modulo its wrap)."""
    return BRAKE_COMMAND.encode(SAFE_COMMAND._replace(cycle_counter=cycle_counter % CYCLE_COUNTER_MODULO),
                                e2e_counter % COUNTER_MODULO)


def send_safe_commands(bus: can.BusABC, first_cycle: int, e2e_counter: int,
                       on_sent: Callable[[float, bytes], None] | None = None) -> SafeStop:
    """Send the safe command SAFE_COMMAND_CYCLES times from cycle `first_cycle` on, one a
    period; never raises. `on_sent(t_monotonic, data)` for each frame the bus took (the
    run's can.log); its own errors are ignored too."""
    sent = attempts = 0
    first_error = None
    cycle = first_cycle
    give_up = time.monotonic() + SAFE_SEND_WINDOW_S
    while sent < SAFE_COMMAND_CYCLES and time.monotonic() < give_up:
        attempts += 1
        data = safe_frame(cycle, e2e_counter)
        try:
            bus.send(can.Message(arbitration_id=BRAKE_COMMAND.frame_id, data=data, is_extended_id=False),
                     timeout=PERIOD_S)
        except Exception as exc:  # whatever the bus says, the next period tries again
            first_error = first_error or f"{type(exc).__name__}: {exc}"
        else:
            sent += 1
            e2e_counter += 1
            if on_sent is not None:
                try:
                    on_sent(time.monotonic(), data)
                except Exception:  # a dead telemetry must not stop the safe command
                    on_sent = None
        cycle += 1
        if sent < SAFE_COMMAND_CYCLES:
            time.sleep(PERIOD_S)
    return SafeStop(sent, attempts, first_error)
