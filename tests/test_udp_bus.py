"""The host-local bus (firmware_protocol/udp_bus.py): python-can's udp_multicast wire, whose
own frames the kernel drops. What it must keep: frames never leave the host (hop limit 0
on the socket that sends), every other node's frames arrive (python-can's own bus and a
second abs-hil), and a received frame is the one python-can would have built."""

import socket
import struct
import time

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_protocol.bus import BusConfig, open_bus
from firmware_protocol.udp_bus import HostLocalUdpBus

from helpers import free_port


def _python_can_bus(config: BusConfig) -> can.BusABC:
    return can.Bus(interface="udp_multicast", channel=config.channel, port=config.port, hop_limit=0, fd=False)


def test_the_socket_that_sends_keeps_frames_on_this_host():
    with open_bus(BusConfig(port=free_port())) as bus:
        assert isinstance(bus, HostLocalUdpBus) and bus.own_frames_filtered
        ttl = bus._tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL)
        loop = bus._tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP)
    assert (ttl, loop) == (0, 1)  # hop limit 0: only the loopback copy exists
    with pytest.raises(ValueError, match="hop_limit=1 would let frames leave this host"):
        HostLocalUdpBus(channel="239.74.163.2", port=free_port(), hop_limit=1)


def test_a_node_never_reads_its_own_frames_and_every_other_node_reads_them():
    config = BusConfig(port=free_port())
    frame = can.Message(arbitration_id=0x101, data=bytes(range(8)), is_extended_id=False)
    with open_bus(config) as rig, open_bus(config) as controller, open_bus(config) as second, \
            _python_can_bus(config) as listener:
        controller.send(frame)
        heard = {name: bus.recv(0.2) for name, bus in
                 (("rig", rig), ("second abs-hil", second), ("python-can", listener))}
        assert controller.recv(0.2) is None  # its own, dropped in the kernel
        listener.send(frame)
        from_python_can = controller.recv(0.2)
    for name, msg in heard.items():
        assert msg is not None and msg.arbitration_id == 0x101 and bytes(msg.data) == bytes(range(8)), name
    assert from_python_can is not None and bytes(from_python_can.data) == bytes(range(8))


PORT = free_port()  # one bus port for every example


@settings(max_examples=40, deadline=None)
@given(frame_id=st.integers(0, 0x7FF), data=st.binary(max_size=8), extended=st.booleans(),
       remote=st.booleans())
def test_a_received_frame_is_the_one_python_can_builds(frame_id, data, extended, remote):
    config = BusConfig(port=PORT)
    sent = can.Message(arbitration_id=frame_id, data=b"" if remote else data, is_extended_id=extended,
                       is_remote_frame=remote, dlc=len(data) if remote else None)
    with open_bus(config) as ours, _python_can_bus(config) as theirs, open_bus(config) as sender:
        sender.send(sent)
        a, b = ours.recv(0.5), theirs.recv(0.5)
    assert a is not None and b is not None
    assert a.equals(b, timestamp_delta=0.05), (a, b)  # each socket's own kernel stamp
    assert a.timestamp == pytest.approx(time.time(), abs=5.0)


def test_a_read_that_does_not_wait_returns_at_once_and_a_timeout_is_kept():
    with open_bus(BusConfig(port=free_port())) as bus:
        t0 = time.monotonic()
        assert bus.recv(0.0) is None
        t1 = time.monotonic()
        assert bus.recv(0.02) is None
        t2 = time.monotonic()
    assert t1 - t0 < 0.01  # derived: no wait at all, a loaded VM's scheduling aside
    assert t2 - t1 >= 0.02


def test_a_datagram_that_is_not_a_frame_is_a_can_error_not_a_crash():
    config = BusConfig(port=free_port())
    with open_bus(config) as bus:
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        out.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack("@I", 0))
        out.sendto(b"\xc1not msgpack", (config.channel, config.port))
        out.close()
        with pytest.raises(can.CanOperationError, match="could not unpack"):
            bus.recv(0.5)
        assert bus.recv(0.0) is None
