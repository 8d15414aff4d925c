"""Receiving one frame stream: length, CRC, sequence and value checks, every rejection counted."""

from __future__ import annotations

from .codec import FrameCodec, FrameError
from .e2e import E2EChecker, E2EStatus


class StreamReceiver:
    """Turns raw payloads of one frame type into typed frames the receiver may act on.

    `accept` returns the frame when its E2E status is usable (OK, OK_SOME_LOST), else
    None; `status` is the last classification. A payload of the wrong length or with an
    undefined enumeration value is rejected and counted, never raised.
    """

    def __init__(self, codec: FrameCodec):
        self.codec = codec
        self.e2e = E2EChecker(codec.max_delta_counter)
        self.wrong_length = 0
        self.undefined_value = 0
        self.status = E2EStatus.NO_NEW_DATA

    def accept(self, data: bytes):
        codec = self.codec
        if len(data) != codec.length:
            self.wrong_length += 1
            self.status = E2EStatus.WRONG_CRC
            return None
        status = self.e2e.check(data[1] & 0x0F, codec.crc_ok(data))  # counter: bits 8..11
        self.status = status
        if status is not E2EStatus.OK and status is not E2EStatus.OK_SOME_LOST:
            return None
        try:
            return codec.decode(data)
        except FrameError:
            self.undefined_value += 1
            return None

    def missed(self) -> None:
        """This period's frame did not arrive."""
        self.status = self.e2e.no_new_data()

    @property
    def rejected(self) -> int:
        c = self.e2e.counts
        return (c[E2EStatus.REPEATED] + c[E2EStatus.WRONG_SEQUENCE] + c[E2EStatus.WRONG_CRC]
                + self.wrong_length + self.undefined_value)

    def summary(self) -> dict[str, int]:
        return {**self.e2e.summary(), "WRONG_LENGTH": self.wrong_length,
                "UNDEFINED_VALUE": self.undefined_value}
