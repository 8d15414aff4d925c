"""A capture made by the project over a real python-can bus, decoded by a third-party tool (cantools)."""

import os
import re
import subprocess
import sys
import time

import can
import pytest

from firmware_protocol.bus import BusConfig, BusUnavailable, open_bus
from firmware_protocol.codec import CODECS, DBC_PATH, E2ESender, field_name
from firmware_protocol.frames import (
    BrakeCommand,
    FirmwareState,
    Request,
    RigStatus,
    RigThresholds,
    RigTiming,
    WheelEncoders,
)

TEST_PORT = 43200 + os.getpid() % 500  # a bus of this test's own


def sample_frames():
    senders = {name: E2ESender(codec) for name, codec in CODECS.items()}
    frames = []
    for k in range(20):
        frames.append(BrakeCommand(Request.BRAKE, k, k / 20, 0.0))
        frames.append(WheelEncoders(k, (k * 977) % 16384, (k * 1013) % 16384, (k * 997) % 4096))
        if k % 5 == 0:
            frames.append(RigStatus(FirmwareState.BRAKING, 0, 0, k % 2, 0, k, k / 20, 0.0, 10 * k))
            frames.append(RigThresholds(k, 196.4, 30.4, 245.2, 0.7))
            frames.append(RigTiming(20 + k, 300 + k, k, 10 * k))
    return [(CODECS[type(f).__name__].frame_id, senders[type(f).__name__].encode(f)) for f in frames]


def test_cantools_decodes_a_capture_to_what_the_project_encoded(tmp_path):
    config = BusConfig(port=TEST_PORT)
    log_path = tmp_path / "can.log"
    sent = sample_frames()
    with open_bus(config) as rx_bus, open_bus(config) as tx_bus:
        writer = can.CanutilsLogWriter(str(log_path), channel="can0")
        notifier = can.Notifier(rx_bus, [writer])
        for frame_id, data in sent:
            tx_bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
            time.sleep(0.0005)
        deadline = time.monotonic() + 2.0
        while sum(1 for _ in log_path.read_text().splitlines()) < len(sent) and time.monotonic() < deadline:
            time.sleep(0.01)
        notifier.stop()
        writer.stop()
    result = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
                            stdin=log_path.open(), capture_output=True, text=True, check=True)
    decoded = [line for line in result.stdout.splitlines() if "::" in line]
    assert len(decoded) == len(sent)
    for (frame_id, data), line in zip(sent, decoded, strict=False):
        name, body = re.search(r":: (\w+)\((.*)\)$", line).groups()
        codec = CODECS[name]
        assert codec.frame_id == frame_id
        theirs = dict(item.split(": ") for item in body.split(", "))
        ours = codec.decode(data)
        for sig_name, text in theirs.items():
            value = getattr(ours, field_name(next(s for s in _signals(name) if s.name == sig_name)))
            token = text.split()[0]  # cantools appends the unit
            if hasattr(value, "name"):
                assert token == value.name, (name, sig_name)
            else:
                assert float(token) == value, (name, sig_name)


def _signals(name):
    import cantools
    return cantools.database.load_file(str(DBC_PATH)).get_message_by_name(name).signals


def test_the_multicast_bus_must_stay_on_this_host_hop_limit_0():
    with pytest.raises(ValueError, match="would let frames leave this host"):
        BusConfig(hop_limit=1)


def _has_socketcan() -> bool:
    import socket
    try:
        socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        return os.path.exists("/sys/class/net/vcan0")
    except (AttributeError, OSError):
        return False


def test_a_missing_socketcan_interface_says_what_to_check():
    if _has_socketcan():
        pytest.skip("this machine has vcan0, so the missing-interface path is not reachable with it "
                    "(tests/test_socketcan.py covers vcan0)")
    with pytest.raises(BusUnavailable, match="cannot open CAN bus socketcan vcan0.*ip link"):
        open_bus(BusConfig(interface="socketcan", channel="vcan0"))
