"""Which CAN bus to join: one config for both sides, opened through python-can.

- `udp_multicast` (the default): host-local, hop_limit 0, so no frame leaves the
  machine. It has no back-pressure (about 256 unread frames fill the socket buffer;
  later ones are dropped silently). open_bus opens it as firmware_protocol/udp_bus.py's
  HostLocalUdpBus: python-can's wire, but the kernel drops a node's own frames before they
  wake it, and buses on one host are separated by group address (channel) as well as by
  port (python-can binds every bus to the port on all addresses; IP_MULTICAST_ALL = 0).
- `socketcan` on `vcan0` or `can0` where the kernel has SocketCAN: a node does not
  receive its own frames (`receive_own_messages=False`), and a node that names the
  frames it needs gets only those, filtered in the kernel (`can_filters`).
- any other python-can interface (a USB adapter) by name, with its channel.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path

import can

from firmware_protocol.udp_bus import HostLocalUdpBus

# How help texts name the default bus; the module docstring says why it is safe.
HOST_LOCAL_BUS = "the host-local udp_multicast bus with hop_limit 0"
UDP_DEFAULT_GROUP = "239.74.163.2"
UDP_DEFAULT_PORT = 43113
# The SIL harness's in-process bus (sil_harness/inline_bus.py), a python-can plugin by this name.
INLINE_INTERFACE = "abs_hil_inline"
# Interfaces that exist only on this host, whatever their channel: no frame sent on one
# can reach a CAN adapter (udp_multicast: with hop_limit 0, which BusConfig enforces).
HOST_LOCAL_INTERFACES = frozenset(("udp_multicast", "virtual", INLINE_INTERFACE))  # udp_multicast: hop_limit 0
VIRTUAL_SOCKETCAN_PREFIX = "vcan"


@dataclass(frozen=True)
class BusConfig:
    interface: str = "udp_multicast"   # host-local only with hop_limit 0 (below, enforced)
    channel: str = UDP_DEFAULT_GROUP
    port: int = UDP_DEFAULT_PORT       # udp_multicast (hop_limit 0) only
    hop_limit: int = 0                 # udp_multicast only; must stay 0
    bitrate: int = 1_000_000           # real adapters; the contract's bus load assumes 1 Mbit/s

    def __post_init__(self) -> None:
        if self.interface not in can.interfaces.VALID_INTERFACES:
            raise ValueError(f"interface={self.interface!r} is not a python-can interface; allowed: "
                             f"{', '.join(sorted(can.interfaces.VALID_INTERFACES))}")
        if self.interface == "udp_multicast" and self.hop_limit != 0:
            raise ValueError(f"hop_limit={self.hop_limit} would let frames leave this host; "
                             "allowed: 0 (the multicast bus is host-local only here)")
        if not 1 <= self.port <= 65535:
            raise ValueError(f"port={self.port} out of range, allowed [1, 65535]")
        if self.bitrate not in (125_000, 250_000, 500_000, 1_000_000):
            raise ValueError(f"bitrate={self.bitrate} not allowed, allowed: 125000, 250000, 500000, 1000000")

    def describe(self) -> str:
        if self.interface == "udp_multicast":
            return f"udp_multicast {self.channel} port {self.port} (host-local, hop_limit 0)"
        return f"{self.interface} {self.channel}"


def hardware_reach(config: BusConfig, sysfs: Path = Path("/sys/class/net")) -> str | None:
    """Why frames sent on this bus could reach a CAN adapter (and a rig behind it), or None
    when they cannot: one of HOST_LOCAL_INTERFACES, or SocketCAN on a virtual device
    (vcan*, and where it exists here it is no physical adapter: it has no `device` in sysfs)."""
    if config.interface in HOST_LOCAL_INTERFACES:
        if config.interface == "udp_multicast" and config.hop_limit != 0:
            return f"udp_multicast with hop_limit {config.hop_limit} leaves this host"
        return None
    if config.interface == "socketcan" and config.channel.startswith(VIRTUAL_SOCKETCAN_PREFIX):
        if (sysfs / config.channel / "device").exists():
            return f"socketcan {config.channel} is a physical adapter on this machine, not a vcan"
        return None
    return f"{config.describe()} can reach a CAN adapter"


class BusUnavailable(RuntimeError):
    """The configured bus cannot be opened; the message says what to check."""


MAX_DISCARDED_FRAMES = 100_000  # a bus that never falls quiet must not hold up a start


def discard_queued(bus: can.BusABC) -> int:
    """Read off, without waiting, every frame the bus has queued; return how many.

    A node that opened its bus before it was ready to listen (the controller opens it
    first, then starts its logger and the emulator) finds the peer's periodic frames piled
    up, and on the host-local bus (hop_limit 0), whose full socket buffer drops later
    frames, with a hole in them that the receivers' freshness checks would rightly refuse."""
    discarded = 0
    while discarded < MAX_DISCARDED_FRAMES and bus.recv(0.0) is not None:
        discarded += 1
    return discarded


# python-can binds a SocketCAN socket before it sets the kernel filter: a frame that came in
# between is queued unfiltered (one frame of a flood got through in a guest run of
# tests/test_socketcan.py). At most this many are read off right after the open.
PRE_FILTER_DRAIN_FRAMES = 1000


def _drop_frames_queued_before_the_filter(bus: can.BusABC) -> None:
    """Frames queued while the socket had no filter yet; none of them was sent to this node
    after it opened its bus."""
    for _ in range(PRE_FILTER_DRAIN_FRAMES):
        if bus.recv(0.0) is None:
            return


def open_bus(config: BusConfig, receive_ids: Collection[int] | None = None) -> can.BusABC:
    """The bus of `config`. receive_ids: the 11-bit IDs this node reads (None: all); where
    the interface filters in the kernel (SocketCAN) it delivers only those."""
    try:
        if config.interface == "udp_multicast":  # hop_limit is 0: BusConfig refuses anything else
            return HostLocalUdpBus(channel=config.channel, port=config.port, hop_limit=config.hop_limit)
        if config.interface == "socketcan":
            filters = None if receive_ids is None else [
                {"can_id": frame_id, "can_mask": 0x7FF, "extended": False} for frame_id in sorted(receive_ids)]
            bus = can.Bus(interface="socketcan", channel=config.channel, receive_own_messages=False,
                          can_filters=filters)
            if filters is not None:
                _drop_frames_queued_before_the_filter(bus)
            return bus
        if config.interface == "virtual":
            return can.Bus(interface="virtual", channel=config.channel)
        return can.Bus(interface=config.interface, channel=config.channel, bitrate=config.bitrate)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        hint = ""
        if config.interface == "socketcan":
            hint = (f"; check that '{config.channel}' exists ('ip link show {config.channel}'; for vcan: "
                    f"'modprobe vcan && ip link add dev {config.channel} type vcan && "
                    f"ip link set up {config.channel}')")
        raise BusUnavailable(f"cannot open CAN bus {config.describe()}: {exc}{hint}") from None
