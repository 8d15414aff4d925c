"""End-to-end protection of the cyclic frames, as AUTOSAR E2E profile 11 (DataIDMode BOTH).

Layout in every protected frame: byte 0 is the CRC, bits 8..11 the counter (0..14).
CRC: CRC-8/SAE-J1850 (polynomial 0x1D, initial 0xFF, final XOR 0xFF, MSB first; check
value 0x4B over b"123456789") computed over the frame's 16-bit data ID, low byte first,
followed by payload bytes 1..7. The data ID is never sent: a frame from the wrong
sender or of the wrong type fails the CRC.
"""

from __future__ import annotations

from enum import IntEnum

COUNTER_MODULO = 15  # counter values 0..14; 15 is never sent


def _table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE = _table()


def crc8_sae_j1850(data: bytes, state: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 of `data`; pass `state` to continue from a prefix (see crc8_prefix)."""
    table = CRC8_TABLE
    for b in data:
        state = table[state ^ b]
    return state ^ 0xFF


def crc8_prefix(data_id: int) -> int:
    """The CRC register after the data ID bytes: constant per frame, so computed once."""
    state = 0xFF
    for b in (data_id & 0xFF, data_id >> 8):
        state = CRC8_TABLE[state ^ b]
    return state


class E2EStatus(IntEnum):
    OK = 0
    REPEATED = 1
    OK_SOME_LOST = 2
    WRONG_SEQUENCE = 3
    WRONG_CRC = 4
    NO_NEW_DATA = 5

    @property
    def usable(self) -> bool:
        """Whether a receiver may act on the frame's data."""
        return self in (E2EStatus.OK, E2EStatus.OK_SOME_LOST)


class E2EChecker:
    """Sequence check of one frame stream; counts every status for the user.

    delta = (counter - last counter) mod 15: 0 REPEATED, 1 OK, up to max_delta
    OK_SOME_LOST, beyond WRONG_SEQUENCE. The first frame after a reset is OK. A CRC
    mismatch never moves the sequence, nor does one out-of-sequence frame: the stream
    resynchronises only when the next frame follows that one (a restarted sender costs
    one frame, a single stale replay none). Call no_new_data() for a period in which
    the frame did not arrive.
    """

    def __init__(self, max_delta: int):
        if not 1 <= max_delta < COUNTER_MODULO:
            raise ValueError(f"max_delta={max_delta} out of range, allowed [1, 14]")
        self.max_delta = max_delta
        self.counts = [0] * len(E2EStatus)
        self._last: int | None = None
        self._candidate: int | None = None  # counter of the last out-of-sequence frame

    def _classify(self, delta: int) -> E2EStatus:
        if delta == 0:
            return E2EStatus.REPEATED
        if delta == 1:
            return E2EStatus.OK
        return E2EStatus.OK_SOME_LOST if delta <= self.max_delta else E2EStatus.WRONG_SEQUENCE

    def check(self, counter: int, crc_ok: bool, fresh: bool = False) -> E2EStatus:
        """`fresh`: the frame's cycle number already proved it new (receiver.is_current), so a
        counter jump can only mean lost frames: the stream resynchronises on it at once."""
        if not crc_ok:
            status = E2EStatus.WRONG_CRC
        elif counter >= COUNTER_MODULO:
            status = E2EStatus.WRONG_SEQUENCE  # 15 is not a counter value
        elif self._last is None:
            status = E2EStatus.OK
            self._last = counter
        else:
            status = self._classify((counter - self._last) % COUNTER_MODULO)
            candidate = self._candidate
            if status is E2EStatus.WRONG_SEQUENCE:
                if fresh or (candidate is not None
                             and self._classify((counter - candidate) % COUNTER_MODULO).usable):
                    status = E2EStatus.OK_SOME_LOST  # lost frames, or a restarted sender
                    self._last, self._candidate = counter, None
                else:
                    self._candidate = counter
            elif status is not E2EStatus.REPEATED:
                self._last, self._candidate = counter, None
        self.counts[status] += 1
        return status

    def no_new_data(self) -> E2EStatus:
        self.counts[E2EStatus.NO_NEW_DATA] += 1
        return E2EStatus.NO_NEW_DATA

    def summary(self) -> dict[str, int]:
        return {s.name: self.counts[s] for s in E2EStatus}

    def reset(self) -> None:
        self._last = self._candidate = None
