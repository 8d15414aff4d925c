"""The frame rows the loop puts in the shared-memory rings (firmware_protocol/rings.py) between the
loop and its logger process: the trace ring holds `HilRow`s, the frames ring `FRAME_COLUMNS`.
"""

from __future__ import annotations

# t_kernel: the interface's own receive timestamp (python-can's msg.timestamp: the kernel's
# software timestamp on SocketCAN and on the host-local udp_multicast bus, hop_limit 0), wall
# clock; 0 where it gives none.
FRAME_COLUMNS = ("t_mono", "t_kernel", "frame_id", "is_rx", "dlc", *(f"b{i}" for i in range(8)))
EXTENDED_ID_FLAG = 0x8000_0000  # frame_id | this: a 29-bit identifier (the contract uses 11-bit ones)
_PAD = (0,) * 8
# The frames ring's rows per trace row: a cycle logs its command and its reply, and now and
# then a RigStatus, RigTiming or RigThresholds; 4 leaves the frames ring the roomier one.
FRAMES_PER_TRACE_ROW = 4


def frame_row(t_mono: float, frame_id: int, data: bytes, is_rx: bool, t_kernel: float = 0.0) -> tuple:
    return (t_mono, t_kernel, frame_id, is_rx, len(data), *data, *_PAD[len(data):])
