"""Encode and decode the contract's frames, with E2E protection, on a fast path derived
from the DBC (firmware_protocol/abs_rig.dbc, the single source of truth).

cantools reads the DBC once at import; each frame then packs as one little-endian
64-bit integer (every signal is Intel byte order and unsigned), about ten times faster
than cantools' own encode. A property test keeps the bytes identical to cantools'.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import cantools

from .e2e import COUNTER_MODULO, CRC8_TABLE, crc8_prefix
from .frames import BrakeCommand, FirmwareState, Request, RigStatus, RigThresholds, RigTiming, WheelEncoders

DBC_PATH = Path(__file__).with_name("abs_rig.dbc")
_UNIT_SUFFIX = {"us": "_us", "ms": "_ms", "rad/s": "_radps"}
_ENUMS = {("BrakeCommand", "Request"): Request, ("RigStatus", "State"): FirmwareState}
FRAME_TYPES: dict[str, type] = {t.__name__: t for t in (BrakeCommand, WheelEncoders, RigStatus, RigTiming,
                                                          RigThresholds)}


class FrameError(ValueError):
    """A frame that cannot be encoded or decoded; the message names frame and signal."""


def field_name(signal: cantools.database.Signal) -> str:
    snake = re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", signal.name).lower()
    return snake + _UNIT_SUFFIX.get(signal.unit or "", "")


class FrameCodec:
    """One frame type: typed value <-> 8 bytes, CRC computed on encode and checked on decode.

    `encode(frame, counter_override=None)` and `decode(data)` are straight-line functions
    generated from the DBC's signal layout when the codec is built (as collections.namedtuple
    does); `source` holds them.
    """

    def __init__(self, message: cantools.database.Message, frame_type: type[NamedTuple]):
        self.name = message.name
        self.frame_id = message.frame_id
        self.length = message.length
        assert message.dbc is not None  # a message loaded from a DBC file has its attributes
        attrs: dict[str, Any] = {k: v.value for k, v in message.dbc.attributes.items()}
        self.cycle_time_s = attrs["GenMsgCycleTime"] / 1000.0
        self.data_id = attrs["E2EDataID"]
        self.max_delta_counter = attrs["E2EMaxDeltaCounter"]
        self.freshness = _freshness(message, attrs)
        self.frame_type = frame_type
        by_field = {field_name(sig): sig for sig in message.signals}
        unbounded = [sig.name for sig in message.signals if sig.minimum is None or sig.maximum is None]
        if unbounded:
            raise ValueError(f"{message.name}: signals without a DBC range: {', '.join(unbounded)}")
        if set(by_field) != set(frame_type._fields):
            raise ValueError(f"{message.name}: DBC signals {sorted(by_field)} differ from "
                             f"{frame_type.__name__} fields {sorted(frame_type._fields)}")
        self.signal_bits = {f: sig.length for f, sig in by_field.items()}
        self.resolution = {f: sig.scale for f, sig in by_field.items()}  # one step of each signal, in its unit
        # (start bit, width) of each field, in the frame type's order: raw integers, as an
        # integer-only firmware packs them (pack_raw, unpack_raw)
        self.layout = tuple((by_field[f].start, by_field[f].length) for f in frame_type._fields)
        self._start = crc8_prefix(self.data_id)
        self.source = _generate(message.name, self.length, frame_type, by_field)
        namespace: dict[str, Any] = {"T": CRC8_TABLE, "START": crc8_prefix(self.data_id), "FrameError": FrameError,
                     "make": frame_type._make, "out_of_range": out_of_range,
                     **{f"E_{sig.name}": tuple(_ENUMS[(message.name, sig.name)])
                        for sig in message.signals if (message.name, sig.name) in _ENUMS}}
        exec(compile(self.source, f"<codec {message.name}>", "exec"), namespace)
        self.encode: Callable[..., bytes] = namespace["encode"]   # (frame, counter_override=None)
        self.decode: Callable[[bytes | bytearray], Any] = namespace["decode"]  # a frame_type
        self.crc_ok: Callable[[bytes | bytearray], bool] = namespace["crc_ok"]


    def unpack_raw(self, data: bytes | bytearray) -> tuple[int, ...]:
        """Every signal's raw value, in the frame type's field order (no range or length check)."""
        v = int.from_bytes(data, "little")
        return tuple(v >> start & ((1 << length) - 1) for start, length in self.layout)

    def pack_raw(self, raw: tuple[int, ...]) -> bytes:
        """Raw values in field order (the CRC's is ignored, computed) -> the protected frame."""
        v = 0
        for value, (start, length) in zip(raw, self.layout, strict=True):
            v |= (value & ((1 << length) - 1)) << start
        b = v.to_bytes(self.length, "little")
        s = self._start
        for i in range(1, self.length):
            s = CRC8_TABLE[s ^ b[i]]
        return bytes((s ^ 0xFF,)) + b[1:]


class FreshnessRule(NamedTuple):
    """From the DBC's FreshnessSignal and FreshnessWindow (ms): a frame is fresh when its
    `field` is 1..max_step ahead, modulo `modulo`, of the last fresh frame's."""
    field: str
    modulo: int
    max_step: int
    window_s: float


def _freshness(message: cantools.database.Message, attrs: dict[str, Any]) -> FreshnessRule | None:
    name = attrs.get("FreshnessSignal")
    if not name:
        return None
    signal = message.get_signal_by_name(name)
    window_ms = attrs["FreshnessWindow"]
    step_ms = 1 if signal.unit == "ms" else attrs["GenMsgCycleTime"]  # a time, or a frame sequence
    return FreshnessRule(field_name(signal), 1 << signal.length, window_ms // step_ms, window_ms / 1000.0)


def _generate(name: str, length: int, frame_type: type[NamedTuple],
              by_field: dict[str, cantools.database.Signal]) -> str:
    """Python source of encode, crc_ok and decode for one frame type.

    On the hot path each is one expression per step; the slow path (an out-of-range
    value) re-checks field by field only to name the culprit.
    """
    fields = frame_type._fields
    ranges, terms, values = [], [], []
    for f in fields:
        sig = by_field[f]
        identity = sig.scale == 1 and sig.offset == 0
        mask = (1 << sig.length) - 1
        extract = f"(v >> {sig.start} & {mask})"
        if (name, sig.name) in _ENUMS:
            values.append(f"E_{sig.name}[{extract}]")
        elif identity:
            values.append(extract)
        else:
            values.append(f"{extract} * {sig.scale!r}" + (f" + {sig.offset!r}" if sig.offset else ""))
        if sig.name == "CRC":
            continue  # computed, never taken from the caller
        ranges.append(f"{sig.minimum!r} <= {f} <= {sig.maximum!r}")
        # Same arithmetic as cantools: round((value - offset) / scale).
        scaled = f if not sig.offset else f"({f} - {sig.offset!r})"
        raw = f if identity else f"round({scaled} / {sig.scale!r})"
        terms.append(f"{raw} << {sig.start}" if sig.start else raw)
    limits = {f: (by_field[f].minimum, by_field[f].maximum) for f in fields if by_field[f].name != "CRC"}
    crc_steps = "".join(f"    s = T[s ^ b[{i}]]\n" for i in range(1, length))
    return (
        f"LIMITS = {limits!r}\n\n"
        f"def encode(frame, counter_override=None):\n"
        f"    {', '.join(fields)}, = frame\n"
        f"    if counter_override is not None:\n"
        f"        counter = counter_override\n"
        f"    if not ({' and '.join(ranges)}):\n"
        f"        raise FrameError(out_of_range({name!r}, frame, LIMITS))\n"
        f"    try:\n"
        f"        b = ({' | '.join(terms)}).to_bytes({length}, 'little')\n"
        f"    except TypeError:\n"
        f"        raise FrameError(f\"{name}: an integer signal was given a non-integer value\") from None\n"
        f"    s = START\n{crc_steps}"
        f"    return bytes((s ^ 0xFF,)) + b[1:]\n\n"
        f"def crc_ok(b):\n"
        f"    s = START\n{crc_steps}"
        f"    return b[0] == s ^ 0xFF\n\n"
        f"def decode(data):\n"
        f"    if len(data) != {length}:\n"
        f"        raise FrameError(f\"{name}: {{len(data)}} bytes, expected {length}\")\n"
        f"    v = int.from_bytes(data, 'little')\n"
        f"    try:\n"
        f"        return make(({', '.join(values)},))\n"
        f"    except IndexError:\n"
        f"        raise FrameError(f\"{name}: an enumerated signal holds an undefined value\") from None\n"
    )


def out_of_range(name: str, frame: NamedTuple, limits: dict[str, tuple[float, float]]) -> str:
    for field, (lo, hi) in limits.items():
        value = getattr(frame, field)
        if not lo <= value <= hi:
            return f"{name}.{field}={value!r} out of range, allowed [{lo:g}, {hi:g}]"
    return f"{name}: out of range"


def load_codecs(path: Path = DBC_PATH) -> dict[str, FrameCodec]:
    db = cantools.database.load_file(str(path))
    assert isinstance(db, cantools.database.can.Database)  # a .dbc file loads as a CAN database
    return {m.name: FrameCodec(m, FRAME_TYPES[m.name]) for m in db.messages}


CODECS = load_codecs()
BRAKE_COMMAND = CODECS["BrakeCommand"]
WHEEL_ENCODERS = CODECS["WheelEncoders"]
RIG_STATUS = CODECS["RigStatus"]
RIG_THRESHOLDS = CODECS["RigThresholds"]
RIG_TIMING = CODECS["RigTiming"]
BY_ID = {c.frame_id: c for c in CODECS.values()}


class E2ESender:
    """Stamps the E2E counter (0..14, +1 per frame) on each frame of one stream."""

    def __init__(self, codec: FrameCodec):
        self.codec = codec
        self.counter = 0

    def encode(self, frame: NamedTuple) -> bytes:
        data = self.codec.encode(frame, self.counter)
        self.counter = (self.counter + 1) % COUNTER_MODULO
        return data
