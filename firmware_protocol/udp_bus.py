"""python-can's `udp_multicast`, host-local (hop_limit 0 only), that does not read its own frames back.

On the same wire as python-can's (one msgpack datagram a frame, to the group and port),
so `can.logger` or `can.viewer` on the group hear every frame. The difference: python-can
sends from the socket it receives on, and Linux loops a multicast datagram back to every
socket of the group on the host, the sender's included; each node then woke up and read
each of its own frames, to throw it away in Python (about 40 % of a realtime process's
receive calls). Here a node sends from a socket of its own, on an ephemeral port, and its
receiving socket carries a kernel filter (classic BPF) that drops datagrams from that
port: its own frames never reach it, as on SocketCAN with `receive_own_messages=False`.
Any other node's frames, a second abs-hil's included, still do.
"""

from __future__ import annotations

import ctypes
import select
import socket
import struct

import can
import msgpack
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message

SO_ATTACH_FILTER = getattr(socket, "SO_ATTACH_FILTER", 26)  # Linux; not in Python's socket module
IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)  # Linux; not in Python's socket module

_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # python-can sets it on Linux
_TIMESPEC = struct.Struct("@ll")

# Classic BPF (linux/filter.h). A UDP socket's filter sees the datagram from its UDP header,
# whose first two bytes are the source port.
_BPF_LD_H_ABS = 0x28   # A = the halfword at k (network order)
_BPF_JEQ_K = 0x15      # A == k ? jump jt : jump jf
_BPF_RET_K = 0x06      # keep k bytes (0: drop)
_KEEP_ALL = 0xFFFFFFFF


def _attach_filter(sock: socket.socket, program: list[tuple[int, int, int, int]]) -> None:
    """Attach a classic BPF program (code, jt, jf, k) to sock; the kernel copies it."""
    code = ctypes.create_string_buffer(b"".join(struct.pack("=HBBI", *op) for op in program))
    sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER,
                    struct.pack("@HP", len(program), ctypes.addressof(code)))


def drop_from_port(port: int) -> list[tuple[int, int, int, int]]:
    """The filter that drops every datagram whose UDP source port is `port`."""
    return [(_BPF_LD_H_ABS, 0, 0, 0), (_BPF_JEQ_K, 0, 1, port), (_BPF_RET_K, 0, 0, 0), (_BPF_RET_K, 0, 0, _KEEP_ALL)]


DROP_ALL = [(_BPF_RET_K, 0, 0, 0)]


class HostLocalUdpBus(UdpMulticastBus):
    """python-can's UdpMulticastBus (CAN 2.0 frames) whose own frames the kernel drops; its
    frames never leave the host: hop_limit must be 0, on both of its sockets.

    `own_frames_filtered` says whether that holds: where the kernel has no socket filters
    (not Linux) the bus sends as python-can does, and its own frames come back."""

    def __init__(self, channel: str, port: int, hop_limit: int = 0) -> None:
        if hop_limit != 0:
            raise ValueError(f"hop_limit={hop_limit} would let frames leave this host; allowed: 0")
        super().__init__(channel=channel, port=port, hop_limit=hop_limit, fd=False, receive_own_messages=False)
        rx: socket.socket = self._multicast._socket
        self._tx: socket.socket | None = None
        self._tx_timeout: float | None = None  # the sending socket's, set only when a send asks another
        self._destination = (self._multicast.group, port)
        self._rx, self._readable = rx, [rx]
        if rx.family == socket.AF_INET:
            try:  # python-can binds to all addresses: without this, every group on the port arrives
                rx.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
            except OSError:
                pass  # not Linux: buses then need distinct ports to stay apart
        try:
            self._tx = _sending_socket(rx.family, hop_limit)
            _attach_filter(rx, drop_from_port(self._tx.getsockname()[1]))
        except OSError:
            if self._tx is not None:
                self._tx.close()
            self._tx = None  # python-can's own sending, with its own frames echoed

    @property
    def own_frames_filtered(self) -> bool:
        return self._tx is not None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """python-can's receive, in fewer steps: no select() for a read that does not wait,
        and the frame built straight from its datagram (a 1 kHz loop receives every
        millisecond, and each step is CPU it shares with its peer)."""
        mc = self._multicast
        if not mc.timestamp_nanosecond:
            return super()._recv_internal(timeout)
        try:
            if (timeout is None or timeout > 0.0) and not select.select(self._readable, (), (), timeout)[0]:
                return None, False
            data, ancillary, _, _ = self._rx.recvmsg(mc.max_buffer, mc.received_ancillary_buffer_size,
                                                     socket.MSG_DONTWAIT)
        except BlockingIOError:
            return None, False
        except OSError as exc:
            raise can.CanOperationError(f"Failed to receive from the IP/UDP socket: {exc}") from exc
        if len(ancillary) != 1 or ancillary[0][:2] != (socket.SOL_SOCKET, _SO_TIMESTAMPNS):
            raise can.CanOperationError("the datagram came without its receive timestamp")
        seconds, nanoseconds = _TIMESPEC.unpack(ancillary[0][2])
        try:
            fields = msgpack.unpackb(data, raw=False)
            fields["timestamp"] = seconds + nanoseconds * 1e-9
            msg = can.Message(check=True, **fields)
        except Exception as exc:
            raise can.CanOperationError("could not unpack received message") from exc
        if msg.is_fd:
            return None, False  # CAN FD is off on this bus, as python-can ignores such frames
        return msg, self._filters is None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._tx is None:
            super().send(msg, timeout)
            return
        if msg.is_fd:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        data = pack_message(msg)
        if timeout != self._tx_timeout:
            self._tx_timeout = timeout
            self._tx.settimeout(timeout)
        try:
            if self._tx.sendto(data, self._destination) < len(data):
                raise can.CanTimeoutError()
        except TimeoutError:
            raise can.CanTimeoutError() from None
        except OSError as error:
            raise can.CanOperationError("failed to send via socket") from error

    def shutdown(self) -> None:
        super().shutdown()
        if self._tx is not None:
            self._tx.close()


def _sending_socket(family: socket.AddressFamily, hop_limit: int) -> socket.socket:
    """A socket that sends to the group with python-can's options (the hop limit, 0: looped
    back to this host only) and receives nothing."""
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        ttl = struct.pack("@I", hop_limit)
        if family == socket.AF_INET:
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            sock.bind(("0.0.0.0", 0))
        else:
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, ttl)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_LOOP, 1)
            sock.bind(("::", 0))
        _attach_filter(sock, DROP_ALL)
    except OSError:
        sock.close()
        raise
    return sock
