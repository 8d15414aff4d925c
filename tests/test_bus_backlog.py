"""Frames a node's bus queued before it listened: read off at once and counted, so its
first cycle starts on the next frame sent, not on a backlog with holes in it."""

import time

import can

from firmware_protocol.bus import BusConfig, discard_queued, open_bus

from helpers import free_port


def test_a_backlog_larger_than_the_socket_holds_is_read_off_and_the_next_frame_is_the_new_one():
    config = BusConfig(port=free_port())
    with open_bus(config) as rig, open_bus(config) as controller:
        for n in range(1000):  # 5 s of the rig's 10 ms frames: more than the socket buffer holds
            rig.send(can.Message(arbitration_id=0x110, data=n.to_bytes(2, "little"), is_extended_id=False))
        time.sleep(0.2)
        discarded = discard_queued(controller)
        assert 0 < discarded < 1000  # the socket dropped the rest: the hole a freshness check refuses
        assert controller.recv(0.0) is None
        rig.send(can.Message(arbitration_id=0x111, data=b"\x01", is_extended_id=False))
        first = controller.recv(1.0)
    assert first is not None and first.arbitration_id == 0x111
