"""The fast codec against cantools, over the whole signal ranges of the DBC."""

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_protocol.codec import CODECS, DBC_PATH, FrameError, field_name
from firmware_protocol.frames import BrakeCommand, Request

DB = cantools.database.load_file(str(DBC_PATH))


def physical_values(message):
    """Hypothesis strategy: a dict field -> value over each signal's whole DBC range."""
    parts = {}
    for sig in message.signals:
        if sig.name == "CRC":
            continue
        if sig.scale == 1 and sig.offset == 0:
            parts[field_name(sig)] = st.integers(int(sig.minimum), int(sig.maximum))
        elif float(sig.scale).is_integer():
            parts[field_name(sig)] = st.integers(int(sig.minimum), int(sig.maximum))
        else:
            parts[field_name(sig)] = st.floats(sig.minimum, sig.maximum, allow_nan=False)
    return st.fixed_dictionaries(parts)


def raw_payloads(message):
    """Payloads whose every raw signal value lies within its DBC range."""
    parts = []
    for sig in message.signals:
        lo = round((sig.minimum - sig.offset) / sig.scale)
        hi = round((sig.maximum - sig.offset) / sig.scale)
        parts.append(st.integers(lo, hi).map(lambda raw, start=sig.start: raw << start))
    return st.tuples(*parts).map(lambda ints: sum(ints).to_bytes(message.length, "little"))


@pytest.mark.parametrize("message", DB.messages, ids=lambda m: m.name)
@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_encode_is_byte_identical_to_cantools(message, data):
    codec = CODECS[message.name]
    values = data.draw(physical_values(message))
    ours = codec.encode(codec.frame_type(**values, crc=0))
    signals = {sig.name: values[field_name(sig)] for sig in message.signals if sig.name != "CRC"}
    signals["CRC"] = ours[0]
    assert ours == DB.encode_message(message.name, signals, strict=True)


@pytest.mark.parametrize("message", DB.messages, ids=lambda m: m.name)
@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_decode_equals_cantools(message, data):
    payload = data.draw(raw_payloads(message))
    ours = CODECS[message.name].decode(payload)
    theirs = DB.decode_message(message.name, payload, decode_choices=False)
    for sig in message.signals:
        assert getattr(ours, field_name(sig)) == theirs[sig.name], sig.name


def test_encode_rejects_out_of_range_and_nan_with_a_clear_error():
    codec = CODECS["BrakeCommand"]
    with pytest.raises(FrameError, match=r"BrakeCommand.brake_duty=1.2 out of range, allowed \[0, 1\]"):
        codec.encode(BrakeCommand(Request.BRAKE, 1, 1.2, 0.0))
    with pytest.raises(FrameError, match="brake_duty=nan"):
        codec.encode(BrakeCommand(Request.BRAKE, 1, float("nan"), 0.0))
    with pytest.raises(FrameError, match="cycle_counter=4096"):
        codec.encode(BrakeCommand(Request.BRAKE, 4096, 0.5, 0.0))
    with pytest.raises(FrameError, match="non-integer"):
        codec.encode(BrakeCommand(Request.BRAKE, 1.5, 0.5, 0.0))


def test_decode_rejects_wrong_length_and_undefined_enumeration():
    codec = CODECS["BrakeCommand"]
    with pytest.raises(FrameError, match="7 bytes, expected 8"):
        codec.decode(bytes(7))
    with pytest.raises(FrameError, match="undefined value"):
        codec.decode(bytes([0, 0x90, 0, 0, 0, 0, 0, 0]))  # Request 9


def test_frame_types_follow_the_dbc_cycle_times_and_ids():
    assert CODECS["BrakeCommand"].cycle_time_s == 0.001
    assert CODECS["WheelEncoders"].cycle_time_s == 0.001
    assert CODECS["RigStatus"].cycle_time_s == 0.010
    assert all(c.frame_id < 0x800 and c.length == 8 for c in CODECS.values())  # classic CAN, 11-bit
    assert len({c.data_id for c in CODECS.values()}) == len(CODECS)
