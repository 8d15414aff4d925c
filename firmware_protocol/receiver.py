"""Receiving one frame stream: length, CRC, sequence and value checks, every rejection counted."""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

from .codec import FrameCodec, FrameError, FreshnessRule
from .e2e import E2EChecker, E2EStatus


class Freshness:
    """The stale-frame rule of the frames that carry a time or a sequence (README: stale
    frames): fresh when that value is 1..max_step ahead of the last fresh frame's, so a
    replay of any age up to nearly the value's wrap is refused however many arrive in a
    row. Only after a whole window on the receiver's `clock` (s) without a fresh frame
    is the next one taken as the new start: a restarted firmware, or a receiver held up."""

    def __init__(self, rule: FreshnessRule, fields: tuple[str, ...], clock: Callable[[], float]):
        self.rule = rule
        self.index = fields.index(rule.field)
        self.clock = clock
        self._last: int | None = None
        self._last_s = 0.0

    def __call__(self, frame: NamedTuple) -> bool:
        value, now, rule = frame[self.index], self.clock(), self.rule
        if (self._last is not None and now - self._last_s <= rule.window_s
                and not 0 < (value - self._last) % rule.modulo <= rule.max_step):
            return False
        self._last, self._last_s = value, now
        return True


class StreamReceiver:
    """Turns raw payloads of one frame type into typed frames the receiver may act on.

    `accept` returns the frame when its E2E status is usable (OK, OK_SOME_LOST), else
    None; `status` is the last classification. A payload of the wrong length or with an
    undefined enumeration value is rejected and counted, never raised.

    `is_current(frame)`, if given, is asked before the sequence check about every frame
    whose CRC holds: for frames that carry a cycle number it rejects stale replays,
    which a 4-bit counter cannot tell from fresh frames after some loss. Those are
    counted as STALE and leave the sequence alone; a frame it accepts is new, so a
    counter jump only means lost frames (OK_SOME_LOST, the sequence follows it). A frame
    type whose DBC names a freshness signal gets the `Freshness` check on `clock`.
    """

    def __init__(self, codec: FrameCodec, is_current: Callable[[Any], bool] | None = None,
                 clock: Callable[[], float] | None = None):
        if codec.freshness is not None and is_current is None:
            if clock is None:
                raise ValueError(f"{codec.name} carries {codec.freshness.field}: its receiver needs a clock")
            is_current = Freshness(codec.freshness, codec.frame_type._fields, clock)
        self.codec = codec
        self.is_current = is_current
        self.e2e = E2EChecker(codec.max_delta_counter)
        self.wrong_length = 0
        self.undefined_value = 0
        self.stale = 0
        # Every rejection, kept as it happens: the HIL loop reads it into each cycle's trace row.
        self.rejected = 0
        self.status = E2EStatus.NO_NEW_DATA

    def accept(self, data: bytes) -> Any:  # the codec's frame type, or None
        codec = self.codec
        if len(data) != codec.length:
            self.wrong_length += 1
            self.rejected += 1
            self.status = E2EStatus.WRONG_CRC
            return None
        crc_ok = codec.crc_ok(data)
        frame = None
        if crc_ok:
            try:
                frame = codec.decode(data)
            except FrameError:
                self.undefined_value += 1
                self.rejected += 1
                self.status = E2EStatus.WRONG_CRC
                return None
            if self.is_current is not None and not self.is_current(frame):
                self.stale += 1
                self.rejected += 1
                self.status = E2EStatus.WRONG_SEQUENCE
                return None
        status = self.e2e.check(data[1] & 0x0F, crc_ok, fresh=frame is not None and self.is_current is not None)
        self.status = status
        if status is E2EStatus.OK or status is E2EStatus.OK_SOME_LOST:
            return frame
        self.rejected += 1  # REPEATED, WRONG_SEQUENCE or WRONG_CRC
        return None

    def missed(self) -> None:
        """This period's frame did not arrive."""
        self.status = self.e2e.no_new_data()

    def summary(self) -> dict[str, int]:
        return {**self.e2e.summary(), "WRONG_LENGTH": self.wrong_length,
                "UNDEFINED_VALUE": self.undefined_value, "STALE": self.stale}
