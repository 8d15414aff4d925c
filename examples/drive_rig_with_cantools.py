"""Drive the rig (or rig-sim) with nothing but python-can, cantools and the DBC.

    python examples/drive_rig_with_cantools.py [--port 43113]

Spins the road wheel up to the firmware's threshold, brakes with a constant duty, and
watches the firmware go BRAKING -> FULL_BRAKE -> STOPPED; then sends RELEASE, the safe
command, however the loop ended. Everything about the frames,
the E2E CRC and counter included, comes from firmware_protocol/abs_rig.dbc.
"""

import argparse
import time
from pathlib import Path

import can
import cantools

DBC = Path(__file__).resolve().parent.parent / "firmware_protocol" / "abs_rig.dbc"


def crc8_j1850(data: bytes) -> int:
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def protect(message, values: dict) -> bytes:
    """Encode with cantools, then put the E2E CRC over data ID + bytes 1..7 into byte 0."""
    data_id = message.dbc.attributes["E2EDataID"].value
    body = message.encode({**values, message.dbc.attributes["E2ECRCSignal"].value: 0})
    return bytes([crc8_j1850(bytes([data_id & 0xFF, data_id >> 8]) + body[1:])]) + body[1:]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--port", type=int, default=43113)
    parser.add_argument("--brake-duty", type=float, default=0.6)
    parser.add_argument("--timeout", type=float, default=60.0)
    args = parser.parse_args()

    db = cantools.database.load_file(str(DBC))
    command = db.get_message_by_name("BrakeCommand")
    status_msg = db.get_message_by_name("RigStatus")
    bus = can.Bus(interface="udp_multicast", channel="239.74.163.2", port=args.port, hop_limit=0, fd=False)
    counter, cycle, state, seen = 0, 0, None, []
    t_end = time.monotonic() + args.timeout
    try:
        while state != "STOPPED" and time.monotonic() < t_end:
            request = {"IDLE": "SPIN_UP", None: "SPIN_UP", "SPIN_UP": "SPIN_UP"}.get(state, "BRAKE")
            data = protect(command, {"Counter": counter, "Request": request, "CycleCounter": cycle,
                                     "BrakeDuty": args.brake_duty if request == "BRAKE" else 0.0,
                                     "DriveDuty": 1.0 if request == "SPIN_UP" else 0.0})
            bus.send(can.Message(arbitration_id=command.frame_id, data=data, is_extended_id=False))
            counter, cycle = (counter + 1) % 15, (cycle + 1) % 4096
            deadline = time.monotonic() + 0.001
            while (msg := bus.recv(max(deadline - time.monotonic(), 0))) is not None:
                if msg.arbitration_id == status_msg.frame_id:
                    decoded = status_msg.decode(msg.data)
                    new = str(decoded["State"])
                    if new != state:
                        state = new
                        seen.append(state)
                        print(f"firmware state {state}", flush=True)
    finally:
        # Whatever ended the loop (STOPPED, the timeout, Ctrl-C), the last command is the safe
        # one: RELEASE, drive off and brake released (a controller's duty, not the watchdog's).
        for _ in range(5):
            release = protect(command, {"Counter": counter, "Request": "RELEASE", "CycleCounter": cycle,
                                        "BrakeDuty": 0.0, "DriveDuty": 0.0})
            bus.send(can.Message(arbitration_id=command.frame_id, data=release, is_extended_id=False))
            counter, cycle = (counter + 1) % 15, (cycle + 1) % 4096
            time.sleep(0.001)
        bus.shutdown()
    print("states seen:", " -> ".join(seen))


if __name__ == "__main__":
    main()
