"""Seeded, reproducible fault injection on the emulator's side of the link."""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Literal

from firmware_protocol.yamlconfig import check_range

FaultKind = Literal["drop_rx", "drop_tx", "drop", "stall", "delay", "corrupt", "duplicate", "glitch"]


@dataclass(frozen=True)
class FaultEvent:
    """A scripted window: e.g. at 2.0 s drop everything for 30 ms."""
    at_s: float
    kind: FaultKind
    for_s: float = 0.0
    delay_s: float = 0.0      # for kind 'delay'

    def __post_init__(self) -> None:
        check_range("at_s", self.at_s, 0.0)
        check_range("for_s", self.for_s, 0.0, 3600.0)
        check_range("delay_s", self.delay_s, 0.0, 1.0)


@dataclass(frozen=True)
class FaultConfig:
    seed: int = 0
    drop_rx: float = 0.0          # fraction of BrakeCommands lost on the way in
    drop_tx: float = 0.0          # fraction of replies and status frames lost on the way out
    delay_fraction: float = 0.0   # fraction of replies held back by delay_s
    delay_s: float = 0.0
    corrupt: float = 0.0          # fraction of outgoing frames with one byte flipped
    duplicate: float = 0.0        # fraction of outgoing frames sent twice
    glitch: float = 0.0           # fraction of encoder samples off by glitch_counts
    glitch_counts: int = 40
    encoder_jitter_counts: int = 0  # each encoder sample off by a uniform whole count in [-n, n]
    timeline: tuple[FaultEvent, ...] = ()

    def __post_init__(self) -> None:
        for name in ("drop_rx", "drop_tx", "delay_fraction", "corrupt", "duplicate", "glitch"):
            check_range(name, getattr(self, name), 0.0, 1.0)
        check_range("delay_s", self.delay_s, 0.0, 1.0)
        check_range("glitch_counts", self.glitch_counts, -32768, 32767)
        check_range("encoder_jitter_counts", self.encoder_jitter_counts, 0, 1000)

    @property
    def active(self) -> bool:
        return bool(self.drop_rx or self.drop_tx or self.delay_fraction or self.corrupt
                    or self.duplicate or self.glitch or self.encoder_jitter_counts or self.timeline)


class FaultInjector:
    """Decides, frame by frame, what goes wrong; one RNG draw per decision keeps runs repeatable."""

    def __init__(self, config: FaultConfig):
        self.config = config
        self._rng = random.Random(config.seed)
        self.active = config.active  # none configured (the usual run): every decision is "no fault"
        self.injected = {"drop_rx": 0, "drop_tx": 0, "delay": 0, "corrupt": 0, "duplicate": 0,
                         "glitch": 0, "stall": 0, "jittered": 0}

    def _window(self, t_s: float, *kinds: str) -> FaultEvent | None:
        for ev in self.config.timeline:
            if ev.kind in kinds and ev.at_s <= t_s < ev.at_s + ev.for_s:
                return ev
        return None

    def _hit(self, fraction: float) -> bool:
        return fraction > 0.0 and self._rng.random() < fraction

    def stalled(self, t_s: float) -> bool:
        """The firmware does nothing in this window (no frames in or out)."""
        return self.active and self._window(t_s, "stall") is not None

    def drop_incoming(self, t_s: float) -> bool:
        if not self.active:
            return False
        if self._window(t_s, "drop_rx", "drop") or self._hit(self.config.drop_rx):
            self.injected["drop_rx"] += 1
            return True
        return False

    def outgoing(self, t_s: float, data: bytes) -> list[tuple[float, bytes]]:
        """What leaves for one frame the firmware sends: (delay, payload) pairs, maybe none."""
        if not self.active:
            return [(0.0, data)]
        c = self.config
        if self._window(t_s, "drop_tx", "drop") or self._hit(c.drop_tx):
            self.injected["drop_tx"] += 1
            return []
        delay = 0.0
        window = self._window(t_s, "delay")
        if window is not None:
            delay = window.delay_s
        elif self._hit(c.delay_fraction):
            delay = c.delay_s
        if delay:
            self.injected["delay"] += 1
        if self._window(t_s, "corrupt") or self._hit(c.corrupt):
            self.injected["corrupt"] += 1
            i = self._rng.randrange(len(data))
            data = data[:i] + bytes((data[i] ^ (1 << self._rng.randrange(8)),)) + data[i + 1:]
        out = [(delay, data)]
        if self._window(t_s, "duplicate") or self._hit(c.duplicate):
            self.injected["duplicate"] += 1
            out.append((delay, data))
        return out

    def jitter(self) -> tuple[int, int]:
        """Counts to add to this sample of each encoder (wheel, road): the quantiser's noise of
        a real encoder and its sampling edge, as a uniform whole count in [-n, n]."""
        n = self.config.encoder_jitter_counts
        if not n:
            return 0, 0
        wheel, road = self._rng.randint(-n, n), self._rng.randint(-n, n)
        self.injected["jittered"] += bool(wheel) + bool(road)
        return wheel, road

    def glitch(self, t_s: float) -> int:
        """Counts to add to this encoder sample (0 almost always)."""
        if not self.active:
            return 0
        if self._window(t_s, "glitch") or self._hit(self.config.glitch):
            self.injected["glitch"] += 1
            return self.config.glitch_counts
        return 0
