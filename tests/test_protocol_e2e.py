"""E2E protection: every corruption is caught, every sequence fault classified and counted."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS, RIG_THRESHOLDS, WHEEL_ENCODERS, E2ESender
from firmware_protocol.e2e import E2EChecker, E2EStatus, crc8_sae_j1850
from firmware_protocol.frames import BrakeCommand, FirmwareState, Request, RigStatus, RigThresholds, WheelEncoders
from firmware_protocol.receiver import StreamReceiver


def commands(n):
    sender = E2ESender(BRAKE_COMMAND)
    return [sender.encode(BrakeCommand(Request.BRAKE, k, 0.5, 0.0)) for k in range(n)]


def test_crc_is_sae_j1850():
    assert crc8_sae_j1850(b"123456789") == 0x4B


@pytest.mark.parametrize("bit", range(64))
def test_any_single_flipped_bit_is_wrong_crc(bit):
    frame = bytearray(commands(1)[0])
    frame[bit // 8] ^= 1 << (bit % 8)
    rx = StreamReceiver(BRAKE_COMMAND)
    assert rx.accept(bytes(frame)) is None
    assert rx.status is E2EStatus.WRONG_CRC
    assert rx.summary()["WRONG_CRC"] == 1


def test_frame_of_another_type_with_same_payload_fails_the_crc():
    # The data ID is part of the CRC: WheelEncoders bytes are not a valid BrakeCommand.
    data = WHEEL_ENCODERS.encode(WheelEncoders(1, 2, 3, 4))
    assert not BRAKE_COMMAND.crc_ok(data)


def test_sequence_ok_repeated_some_lost_wrong_sequence_no_new_data():
    frames = commands(12)
    rx = StreamReceiver(BRAKE_COMMAND)
    assert rx.accept(frames[0]).cycle_counter == 0 and rx.status is E2EStatus.OK
    assert rx.accept(frames[1]) is not None and rx.status is E2EStatus.OK
    assert rx.accept(frames[1]) is None and rx.status is E2EStatus.REPEATED
    assert rx.accept(frames[4]) is not None and rx.status is E2EStatus.OK_SOME_LOST  # delta 3 = max
    assert rx.accept(frames[9]) is None and rx.status is E2EStatus.WRONG_SEQUENCE    # delta 5
    assert rx.accept(frames[10]) is not None and rx.status is E2EStatus.OK_SOME_LOST  # resynchronised
    assert rx.accept(frames[11]) is not None and rx.status is E2EStatus.OK
    rx.missed()
    assert rx.status is E2EStatus.NO_NEW_DATA
    assert rx.summary() == {"OK": 3, "REPEATED": 1, "OK_SOME_LOST": 2, "WRONG_SEQUENCE": 1,
                            "WRONG_CRC": 0, "NO_NEW_DATA": 1, "WRONG_LENGTH": 0, "UNDEFINED_VALUE": 0,
                            "STALE": 0}
    assert rx.rejected == 2


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 40), st.sampled_from(["as sent", "flipped bit", "short", "missed"])),
                max_size=60))
def test_rejected_counts_every_refused_frame_whatever_the_stream(stream):
    frames = commands(41)
    rx = StreamReceiver(BRAKE_COMMAND)
    refused = 0
    for k, how in stream:
        if how == "missed":
            rx.missed()
            continue
        data = {"as sent": frames[k], "short": frames[k][:7],
                "flipped bit": bytes([frames[k][0] ^ 1]) + frames[k][1:]}[how]
        refused += rx.accept(data) is None
    s = rx.summary()
    assert rx.rejected == refused == sum(s[n] for n in ("REPEATED", "WRONG_SEQUENCE", "WRONG_CRC", "WRONG_LENGTH",
                                                        "UNDEFINED_VALUE", "STALE"))


def test_one_stale_replay_does_not_cost_the_next_genuine_frame():
    frames = commands(30)
    rx = StreamReceiver(BRAKE_COMMAND)
    for f in frames[:20]:
        assert rx.accept(f) is not None
    assert rx.accept(frames[12]) is None and rx.status is E2EStatus.WRONG_SEQUENCE  # 8 frames old
    assert rx.accept(frames[20]) is not None and rx.status is E2EStatus.OK


def test_a_stale_replay_the_counter_cannot_see_is_caught_by_the_cycle_number():
    frames = commands(40)
    last = [None]

    def newer(cmd):
        return last[0] is None or 0 < (cmd.cycle_counter - last[0]) % 4096 < 2048

    rx = StreamReceiver(BRAKE_COMMAND, is_current=newer)
    for f in frames[:30]:
        last[0] = rx.accept(f).cycle_counter
    # 13 frames old: the 4-bit counter is 2 ahead (mod 15), which alone would pass as OK_SOME_LOST
    assert E2EChecker(3)._classify(((frames[16][1] & 0x0F) - (frames[29][1] & 0x0F)) % 15) is E2EStatus.OK_SOME_LOST
    assert rx.accept(frames[16]) is None and rx.summary()["STALE"] == 1
    assert rx.accept(frames[30]) is not None and rx.status is E2EStatus.OK
    # Six lost: the counter alone says WRONG_SEQUENCE, the cycle number says new.
    assert rx.accept(frames[37]) is not None and rx.status is E2EStatus.OK_SOME_LOST
    last[0] = 37
    assert rx.accept(frames[38]) is not None and rx.status is E2EStatus.OK


def test_counter_wraps_from_14_to_0():
    frames = commands(16)
    rx = StreamReceiver(BRAKE_COMMAND)
    statuses = [(rx.accept(f), rx.status)[1] for f in frames]
    assert statuses == [E2EStatus.OK] * 16
    assert frames[15][1] & 0x0F == 0


def test_malformed_payloads_are_counted_not_raised():
    rx = StreamReceiver(BRAKE_COMMAND)
    assert rx.accept(b"\x00\x01") is None
    good = BRAKE_COMMAND.encode(BrakeCommand(Request.BRAKE, 0, 0.1, 0.0))
    undefined = bytearray(good)
    undefined[1] = (undefined[1] & 0x0F) | 0x90  # Request 9
    undefined[0] = crc8_sae_j1850(bytes([0x01, 0x1A]) + bytes(undefined[1:]))
    assert rx.accept(bytes(undefined)) is None
    assert rx.summary()["WRONG_LENGTH"] == 1 and rx.summary()["UNDEFINED_VALUE"] == 1
    assert rx.rejected == 2
    assert rx.accept(good) is not None  # neither moved the sequence


def test_checker_limits():
    with pytest.raises(ValueError):
        E2EChecker(15)


def statuses(n, start_ms=0):
    """RigStatus frames as the firmware sends them, every 10 ms of its clock."""
    sender = E2ESender(RIG_STATUS)
    return [sender.encode(RigStatus(FirmwareState.BRAKING, 0, 0, 0, 0, 0, 0.5, 0.0, (start_ms + 10 * i) % 65536))
            for i in range(n)]


class Clock:
    def __init__(self):
        self.s = 0.0

    def __call__(self) -> float:
        return self.s


def test_a_slower_frame_needs_a_clock_to_check_its_freshness():
    with pytest.raises(ValueError, match="RigStatus carries firmware_time_ms: its receiver needs a clock"):
        StreamReceiver(RIG_STATUS)


def test_status_replays_of_any_age_are_stale_even_many_in_a_row():
    frames, clock = statuses(4200, start_ms=60000), Clock()  # FirmwareTime wraps on the way
    rx = StreamReceiver(RIG_STATUS, clock=clock)
    for i, f in enumerate(frames):
        clock.s = 0.010 * i
        assert rx.accept(f) is not None, i
    for age in range(1, 4001):  # every age at once, with no genuine frame between them
        assert rx.accept(frames[-1 - age]) is None, age
    assert rx.summary()["STALE"] == 4000 and rx.rejected == 4000
    clock.s += 0.010
    assert rx.accept(statuses(4201, start_ms=60000)[-1]) is not None and rx.status is E2EStatus.OK


def test_lost_status_frames_within_the_window_are_taken_and_only_a_silence_restarts_the_clock():
    frames, clock = statuses(60), Clock()
    rx = StreamReceiver(RIG_STATUS, clock=clock)
    for i in (0, 1, 2, 12):  # 9 lost: 100 ms ahead, the window's edge; the counter alone says WRONG_SEQUENCE
        clock.s = 0.010 * i
        assert rx.accept(frames[i]) is not None and rx.status in (E2EStatus.OK, E2EStatus.OK_SOME_LOST), i
    clock.s = 0.010 * 13
    assert rx.accept(frames[24]) is None and rx.summary()["STALE"] == 1  # 120 ms ahead: too far
    clock.s = 0.010 * 12 + 0.101  # the receiver's clock shows a whole window without a fresh frame
    restarted = E2ESender(RIG_STATUS).encode(RigStatus(FirmwareState.IDLE, 0, 0, 0, 0, 0, 0.0, 0.0, 3))
    assert rx.accept(restarted) is not None  # a restarted firmware's clock starts again
    clock.s += 0.010
    assert rx.accept(frames[13]) is None and rx.status is E2EStatus.WRONG_SEQUENCE  # the old clock is gone


def test_threshold_replays_are_stale_by_their_sequence():
    sender, clock = E2ESender(RIG_THRESHOLDS), Clock()
    frames = [sender.encode(RigThresholds(i % 4096, 196.4, 30.4, 245.2, 1.0)) for i in range(4100)]
    rx = StreamReceiver(RIG_THRESHOLDS, clock=clock)
    for i, f in enumerate(frames):
        clock.s = 0.1 * i
        assert rx.accept(f) is not None
    assert all(rx.accept(frames[-1 - age]) is None for age in range(1, 4001))
    assert rx.summary()["STALE"] == 4000
