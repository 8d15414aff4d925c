"""The safe stop's frames: built for any counters without raising, valid to the firmware's
receiver, retried when the bus refuses one, and never a lost frame counted as sent."""

import can
import pytest

from abs_hil.safety.cycle import SAFE_COMMAND, SAFE_COMMAND_CYCLES
from abs_hil.safety.safe_stop import SAFE_SEND_WINDOW_S, safe_frame, send_safe_commands
from firmware_protocol.codec import BRAKE_COMMAND
from firmware_protocol.contract import CYCLE_COUNTER_MODULO, cycle_is_newer
from firmware_protocol.e2e import COUNTER_MODULO
from firmware_protocol.frames import Request
from firmware_protocol.receiver import StreamReceiver


def test_every_pair_of_counters_gives_the_safe_command_with_a_valid_crc():
    for cycle in range(-1, CYCLE_COUNTER_MODULO + 1):  # out of range too: taken modulo the wrap
        for e2e in range(COUNTER_MODULO + 1):
            data = safe_frame(cycle, e2e)
            decoded = BRAKE_COMMAND.decode(data)
            assert BRAKE_COMMAND.crc_ok(data) and decoded.request is Request.RELEASE
            assert (decoded.brake_duty, decoded.drive_duty) == (0.0, 0.0)
            assert (decoded.cycle_counter, decoded.counter) == (cycle % CYCLE_COUNTER_MODULO, e2e % COUNTER_MODULO)


class RefusingBus(can.BusABC):
    """python-can's virtual bus, refusing the first `refuse` sends as a full SocketCAN queue does."""

    def __init__(self, channel: str, refuse: int):
        super().__init__(channel=channel)
        self.inner = can.Bus(interface="virtual", channel=channel)
        self.refuse = refuse

    def send(self, msg, timeout=None):
        if self.refuse:
            self.refuse -= 1
            raise can.CanOperationError("Failed to transmit: [Errno 105] No buffer space available")
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        return None, False

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


def test_refused_sends_are_retried_and_the_rig_takes_every_frame_that_went_out():
    with can.Bus(interface="virtual", channel="safe-stop") as rig, RefusingBus("safe-stop", refuse=2) as bus:
        # The loop's last command: cycle 700, E2E counter 3; the error came after its encode.
        receiver = StreamReceiver(BRAKE_COMMAND, is_current=lambda cmd: cycle_is_newer(cmd.cycle_counter, last[0]))
        last = [700]
        receiver.accept(BRAKE_COMMAND.encode(SAFE_COMMAND._replace(request=Request.BRAKE, cycle_counter=700), 3))
        stop = send_safe_commands(bus, first_cycle=702, e2e_counter=5)
        assert (stop.sent, stop.attempts) == (SAFE_COMMAND_CYCLES, SAFE_COMMAND_CYCLES + 2)
        assert stop.first_error.startswith("CanOperationError: Failed to transmit")
        taken = []
        while (msg := rig.recv(0.1)) is not None:
            cmd = receiver.accept(bytes(msg.data))
            assert cmd is not None, receiver.status  # CRC, E2E counter and cycle all valid to the firmware
            last[0] = cmd.cycle_counter
            taken.append(cmd)
        assert len(taken) == SAFE_COMMAND_CYCLES and all(c.request is Request.RELEASE for c in taken)
        assert [c.counter for c in taken] == [5, 6, 7, 8, 9]  # advanced only for frames the bus took


@pytest.mark.realtime  # it times itself: in make test's part that runs alone
def test_a_bus_that_takes_nothing_is_tried_until_the_watchdog_has_acted_and_never_raises():
    import time
    with RefusingBus("safe-stop-dead", refuse=10**9) as bus:
        start = time.monotonic()
        stop = send_safe_commands(bus, first_cycle=0, e2e_counter=0, on_sent=lambda *_: 1 / 0)
        took_s = time.monotonic() - start
    assert stop.sent == 0 and stop.first_error and stop.attempts > 30
    assert SAFE_SEND_WINDOW_S <= took_s < SAFE_SEND_WINDOW_S + 0.05
