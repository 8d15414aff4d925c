"""python-can interface `inline`: buses in one thread that hand each frame straight on.

The in-process experiment's transport. A frame sent on a channel goes to every other bus
on it: to its receiver callback when it has one (the emulator in lockstep, which answers
there and then), else into its queue for recv(). No thread, no copy, no wait: where
python-can's `virtual` bus pays a deep copy and a thread hand-over per frame, this pays a
call. Receivers must treat a frame as read-only (both ends here only read msg.data).

Registered as a python-can plugin (pyproject's `can.interface` entry points, by the name
firmware_protocol.bus.INLINE_INTERFACE), so the HIL opens it by name like any other
interface. One thread only: nothing else ever fills a queue, so recv() on an empty queue
has nothing to wait for but its timeout.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

import can

_channels: dict[str, list[InlineBus]] = {}


class InlineBus(can.BusABC):
    def __init__(self, channel: str, **kwargs: Any) -> None:
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"inline {channel}"
        self._channel = channel
        self._queue: deque[can.Message] = deque()
        self.on_message: Callable[[can.Message], None] | None = None
        self._peers = _channels.setdefault(channel, [])
        self._peers.append(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        for peer in self._peers:
            if peer is not self:
                if peer.on_message is not None:
                    peer.on_message(msg)
                else:
                    peer._queue.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # python-can's rule: a driver implements this, BusABC.recv does the filtering and the timeout.
        if self._queue:
            return self._queue.popleft(), False
        if timeout is None:  # nothing can arrive while this thread waits: it would wait forever
            raise can.CanOperationError("inline bus: nothing queued, and no peer can send while recv() blocks")
        if timeout > 0:
            time.sleep(timeout)  # a peer that has stopped answering: the caller's timeout runs out
        return None, False

    def shutdown(self) -> None:
        if self in self._peers:
            self._peers.remove(self)
            if not self._peers:
                _channels.pop(self._channel, None)
        super().shutdown()
