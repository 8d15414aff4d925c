"""What rig-sim fit reads of a run (rig_sim/bus_record.py): each command at the firmware time
it was answered at, from the reply's SampleTime (modulo 4.096 ms) unwrapped."""

import numpy as np
import yaml

from firmware_protocol.codec import BRAKE_COMMAND, WHEEL_ENCODERS, E2ESender
from firmware_protocol.frames import BrakeCommand, Request, WheelEncoders
from rig_sim.bus_record import MIN_REPLIES, read_bus_record


def run_folder(tmp_path, clock: str, late: dict[int, float]):
    """A coast-down run of MIN_REPLIES + 500 cycles, each command sent on its cycle but those
    in `late` (cycle -> seconds late, as after a stall of the loop), and each answered when it
    arrives, on a firmware clock 0.3 ms behind the host's: a wheel at 100 rad/s."""
    folder = tmp_path / clock
    folder.mkdir()
    cfg = {"emulator": {"clock": clock},
           "experiment": {"program": "coast_down", "spin_up_speed_kmh": 70.0, "min_speed_kmh": 10.8,
                          "overspeed_kmh": 85.0}}
    (folder / "config.yaml").write_text(yaml.safe_dump(cfg))
    commands, replies = E2ESender(BRAKE_COMMAND), E2ESender(WHEEL_ENCODERS)
    lines, answered_at = [], []
    for k in range(MIN_REPLIES + 500):
        sent_s = 1000.0 + k * 1e-3 + late.get(k, 0.0)
        sample_s = sent_s - 1000.0 - 0.0003
        data = commands.encode(BrakeCommand(Request.RELEASE, k % 4096, 0.0, 0.0))
        lines.append(f"({sent_s:.6f}) can0 {BRAKE_COMMAND.frame_id:03X}#{data.hex().upper()} T")
        counts = int(100.0 * sample_s / (2 * np.pi / 4096)) % (1 << 14)
        reply = replies.encode(WheelEncoders(k % 4096, counts, counts, int(sample_s * 1e6) % 4096))
        lines.append(f"({sent_s + 1e-4:.6f}) can0 {WHEEL_ENCODERS.frame_id:03X}#{reply.hex().upper()} R")
        answered_at.append(sample_s)
    (folder / "can.log").write_text("\n".join(lines) + "\n")
    return folder, np.array(answered_at)


def test_a_command_sent_late_in_realtime_is_placed_at_the_time_the_rig_answered_it(tmp_path):
    # The loop held up 3 ms, then sending the commands it owed one after another: the first
    # is sampled past half the wrap from its cycle, which the cycle count alone placed 4.096 ms
    # early (before the command it follows).
    late = {700: 0.003, 701: 0.0022, 702: 0.0015, 703: 0.0008}
    folder, answered_at = run_folder(tmp_path, "realtime", late)
    rec = read_bus_record(folder)
    assert np.all(np.diff(rec.reply_t_s) > 0)
    assert np.max(np.abs(rec.reply_t_s - (answered_at - answered_at[0]))) < 2e-6  # SampleTime's 1 us


def test_in_lockstep_the_cycles_give_the_firmware_time_whatever_the_hosts_stamps(tmp_path):
    # A lockstep run's host stamps run faster or slower than its firmware's time: here one
    # command's stamp is 3 ms off, and the firmware answered it on its cycle.
    folder, answered_at = run_folder(tmp_path, "lockstep", {})
    text = (folder / "can.log").read_text().replace("(1000.700000)", "(1000.703000)")
    (folder / "can.log").write_text(text)
    rec = read_bus_record(folder)
    assert np.max(np.abs(rec.reply_t_s - (answered_at - answered_at[0]))) < 2e-6
