"""The firmware engineer's page stays true to the DBC and the contract's numbers."""

import re

import cantools

from firmware_protocol.codec import BRAKE_COMMAND, CODECS, DBC_PATH, RIG_STATUS, RIG_THRESHOLDS, field_name
from firmware_protocol.contract import (
    COMMAND_MAX_STEP,
    CONTROLLER_MAX_MISSED_REPLIES,
    CYCLE_COUNTER_MODULO,
    FIRMWARE_REPLY_BUDGET_US,
    REPLY_DEADLINE_S,
    WATCHDOG_TIMEOUT_S,
    bus_load,
    cycle_is_newer,
    frame_bits_worst_case,
)
from firmware_protocol.frames import BrakeCommand, Request

DOC = (DBC_PATH.parent / "README.md").read_text()


def test_every_frame_and_signal_of_the_dbc_is_documented_with_its_bits():
    for message in cantools.database.load_file(str(DBC_PATH)).messages:
        assert f"`{message.name}` — ID 0x{message.frame_id:03X}" in DOC
        section = DOC.split(f"### `{message.name}`")[1].split("###")[0]
        for sig in message.signals:
            first, last = sig.start, sig.start + sig.length - 1
            bits = f"{first}" if first == last else f"{first}–{last}"
            assert f"| {bits} | `{sig.name}` |" in section, (message.name, sig.name)


def test_documented_freshness_is_the_dbcs():
    for codec in CODECS.values():
        rule = codec.freshness
        if rule is not None:
            signal = next(s for s in cantools.database.load_file(str(DBC_PATH)).get_message_by_name(
                codec.name).signals if field_name(s) == rule.field)
            assert f"`{codec.name}` — ID 0x{codec.frame_id:03X}" in DOC
            assert (f"`{codec.name}` — ID 0x{codec.frame_id:03X}, 8 bytes, every {codec.cycle_time_s * 1000:g} ms, "
                    f"Rig → Controller; E2E data ID 0x{codec.data_id:04X}, max delta counter "
                    f"{codec.max_delta_counter}; fresh by `{signal.name}` within {rule.window_s * 1000:g} ms") in DOC


def test_documented_replay_ages_are_the_oldest_the_freshness_rule_refuses():
    for codec, words in ((RIG_STATUS, "status frames"), (RIG_THRESHOLDS, "threshold frames")):
        rule = codec.freshness
        per_frame = round(codec.cycle_time_s * 1000) if rule.field.endswith("_ms") else 1
        oldest = next(age for age in range(1, rule.modulo) if 0 < (-age * per_frame) % rule.modulo <= rule.max_step)
        assert f"{oldest - 1} {words}" in DOC


def test_documented_command_replay_age_is_the_oldest_the_stale_command_rule_refuses():
    oldest = next(age for age in range(1, CYCLE_COUNTER_MODULO) if cycle_is_newer(-age % CYCLE_COUNTER_MODULO, 0))
    assert f"by 1 to {COMMAND_MAX_STEP} (" in DOC
    assert f"up to {oldest - 1} commands old" in DOC


def test_bus_load_is_under_40_percent_at_1_mbit_and_as_documented():
    assert frame_bits_worst_case(8) == 135
    assert bus_load(1_000_000) < 0.40
    assert f"**{100 * bus_load(1_000_000):.1f} % at 1 Mbit/s**" in DOC
    assert f"{100 * bus_load(500_000):.1f} % at\n500 kbit/s" in DOC


def test_documented_timing_matches_the_contract_constants():
    assert f"t_k + {REPLY_DEADLINE_S * 1000:g} ms" in DOC
    assert f"within {FIRMWARE_REPLY_BUDGET_US} µs" in DOC
    assert f"no usable `BrakeCommand` for {WATCHDOG_TIMEOUT_S * 1000:g} ms" in DOC
    assert f"{CONTROLLER_MAX_MISSED_REPLIES} consecutive cycles" in DOC


def test_documented_example_frame():
    example = re.search(r"is `((?:[0-9a-f]{2} ){7}[0-9a-f]{2})`", DOC).group(1)
    data = BRAKE_COMMAND.encode(BrakeCommand(Request.BRAKE, 1234, 0.5432, 0.0, counter=3))
    assert data.hex(" ") == example
