"""The firmware engineer's page stays true to the DBC and the contract's numbers."""

import re

import cantools

from firmware_protocol.codec import BRAKE_COMMAND, DBC_PATH
from firmware_protocol.contract import (CONTROLLER_MAX_MISSED_REPLIES, REPLY_DEADLINE_S, WATCHDOG_TIMEOUT_S,
                                        bus_load, frame_bits_worst_case)
from firmware_protocol.frames import BrakeCommand, Request

DOC = (DBC_PATH.parent / "README.md").read_text()


def test_every_frame_and_signal_of_the_dbc_is_documented():
    for message in cantools.database.load_file(str(DBC_PATH)).messages:
        assert f"`{message.name}` — ID 0x{message.frame_id:03X}" in DOC
        for sig in message.signals:
            assert f"`{sig.name}`" in DOC, (message.name, sig.name)


def test_bus_load_is_under_40_percent_at_1_mbit_and_as_documented():
    assert frame_bits_worst_case(8) == 135
    assert bus_load(1_000_000) < 0.40
    assert f"**{100 * bus_load(1_000_000):.1f} % at 1 Mbit/s**" in DOC
    assert f"{100 * bus_load(500_000):.1f} % at\n500 kbit/s" in DOC


def test_documented_timing_matches_the_contract_constants():
    assert f"t_k + {REPLY_DEADLINE_S * 1000:g} ms" in DOC
    assert f"no usable `BrakeCommand` for {WATCHDOG_TIMEOUT_S * 1000:g} ms" in DOC
    assert f"{CONTROLLER_MAX_MISSED_REPLIES} consecutive cycles" in DOC


def test_documented_example_frame():
    example = re.search(r"is `((?:[0-9a-f]{2} ){7}[0-9a-f]{2})`", DOC).group(1)
    data = BRAKE_COMMAND.encode(BrakeCommand(Request.BRAKE, 1234, 0.5432, 0.0, counter=3))
    assert data.hex(" ") == example
