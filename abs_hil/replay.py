"""`abs-hil replay DIR`: the recorded sensor frames through the controller, offline.

The loop logs every frame it sends and reads, in the order it handled them, so each
BrakeCommand in can.log opens a cycle and the frames after it are what that cycle read.
Whether a frame came in time is a wall-clock fact, recorded in trace.csv (`late_frame`:
the cycle's last frame was read after the reply deadline, so it is in can.log but was
not used). The
controller rebuilt from the run's config.yaml must then send the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import can
import yaml

from firmware_protocol.codec import BRAKE_COMMAND, E2ESender
from firmware_protocol.contract import CYCLE_COUNTER_MODULO
from firmware_protocol.yamlconfig import build

from .config import HilConfig
from .cycle import ControlCycle
from .rings import EXTENDED_ID_FLAG
from .trace import read_csv


@dataclass
class ReplayReport:
    ok: bool
    text: str


def replay_run(run_dir: Path) -> ReplayReport:
    config_path = run_dir / "config.yaml"
    cfg = build(HilConfig, yaml.safe_load(config_path.read_text()), str(config_path))
    cycles = _cycles(run_dir / "can.log")
    if not cycles:
        return ReplayReport(False, f"{run_dir / 'can.log'}: no BrakeCommand frames to replay")
    trace = read_csv(run_dir / "trace.csv")
    late_frame = dict(zip(trace["k"].astype(int), trace["late_frame"].astype(int)))
    control = ControlCycle(cfg)
    sender = E2ESender(BRAKE_COMMAND)
    k = None
    for n, (recorded, frames) in enumerate(cycles):
        counter = BRAKE_COMMAND.decode(recorded).cycle_counter
        k = counter if k is None else k + (counter - k) % CYCLE_COUNTER_MODULO
        ours = sender.encode(control.command._replace(cycle_counter=counter))
        if ours != recorded:
            return ReplayReport(False, f"command {n} (cycle {k}) differs: recorded {recorded.hex()}, "
                                       f"replayed {ours.hex()} ({BRAKE_COMMAND.decode(recorded)} vs "
                                       f"{BRAKE_COMMAND.decode(ours)})")
        control.begin(k)
        in_time = frames[:-1] if late_frame.get(k, 0) else frames
        for frame_id, data in in_time:
            control.on_frame(frame_id, data)
        if len(in_time) < len(frames):
            control.on_late_frame()
        control.compute()
    return ReplayReport(True, f"replayed {len(cycles)} cycles: every BrakeCommand identical to the recording")


def _cycles(log_path: Path) -> list[tuple[bytes, list[tuple[int, bytes]]]]:
    cycles: list[tuple[bytes, list[tuple[int, bytes]]]] = []
    for msg in can.CanutilsLogReader(str(log_path)):
        data = bytes(msg.data)
        if msg.arbitration_id == BRAKE_COMMAND.frame_id and not msg.is_rx:
            cycles.append((data, []))
        elif cycles:  # as the loop saw it: a 29-bit identifier is flagged, never one of ours
            cycles[-1][1].append((msg.arbitration_id | (EXTENDED_ID_FLAG if msg.is_extended_id else 0), data))
    return cycles
