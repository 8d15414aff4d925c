"""What an identification run's folder holds that the rig itself gave: the frames on the bus.

`rig-sim fit` (rig_sim/fit.py) reads a run folder of `abs-hil identify` through this:
the BrakeCommands the controller sent (can.log, direction T) and the WheelEncoders
replies it received (R), each reply paired with its command by the cycle echo. Each
command is placed at the firmware time it was answered at (the reply's SampleTime,
unwrapped by the cycle count in lockstep, by the host's send stamps in realtime), where the
firmware sampled the encoders and then applied it; a command whose reply was lost is placed
on the same grid between the answered ones. The
encoder counts are unwrapped from their low bits. Never truth.csv: a real rig has none.

A folder that is not an identification run, or whose can.log cannot be read, raises
BadRunFolder with one line naming what is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from firmware_protocol.codec import BRAKE_COMMAND, WHEEL_ENCODERS, FrameError
from firmware_protocol.contract import CYCLE_COUNTER_MODULO, PERIOD_S, SAMPLE_TIME_MODULO_US
from firmware_protocol.encoder import count_delta
from firmware_protocol.frames import BrakeCommand
from firmware_protocol.identification import EXPERIMENTS, PROGRAM_KEY
from firmware_protocol.run_files import CAN_LOG, RUN_CONFIG

_COUNT_BITS = WHEEL_ENCODERS.signal_bits["wheel_count"]
MIN_REPLIES = 1000         # a second of replies: less is no experiment


class BadRunFolder(ValueError):
    """Not a usable identification run folder (exit 2; nothing written)."""


@dataclass(frozen=True)
class BusRecord:
    """One identification run as the bus carried it."""
    path: Path
    program: str
    spin_up_speed_kmh: float       # the firmware's thresholds, as the run was configured (checked by the run)
    min_speed_kmh: float
    overspeed_kmh: float
    command_t_s: np.ndarray        # firmware time each command was applied at, from the first
    commands: tuple[BrakeCommand, ...]
    reply_index: np.ndarray        # the commands that were answered (indices into commands)
    wheel_counts: np.ndarray       # their unwrapped counts, from the first reply's
    road_counts: np.ndarray
    realtime: bool = False         # recorded against the wall clock: commands at the host's jittered times

    @property
    def reply_t_s(self) -> np.ndarray:
        return self.command_t_s[self.reply_index]

    @property
    def duration_s(self) -> float:
        return float(self.command_t_s[-1] - self.command_t_s[0])


def read_bus_record(path: Path) -> BusRecord:
    if not path.is_dir():
        raise BadRunFolder(f"{path}: not a folder (give the run folders of abs-hil identify)")
    program, thresholds, lockstep = _run_config(path)
    log = path / CAN_LOG
    try:
        text = log.read_text()
    except OSError as exc:
        raise BadRunFolder(f"{log}: {exc.strerror}") from None
    sent: list[tuple[float, BrakeCommand]] = []
    replies: dict[int, tuple[float, int, int, int]] = {}  # command index -> (host t, wheel, road, sample us)
    last_by_cycle: dict[int, int] = {}
    cmd_id, reply_id = f"{BRAKE_COMMAND.frame_id:03X}", f"{WHEEL_ENCODERS.frame_id:03X}"
    for n, line in enumerate(text.splitlines(), 1):
        try:
            stamp, _channel, frame, direction = line.split()
            ident, payload = frame.split("#")
            t = float(stamp.strip("()"))
            if ident == cmd_id and direction == "T":
                cmd = BRAKE_COMMAND.decode(bytes.fromhex(payload))
                last_by_cycle[cmd.cycle_counter] = len(sent)
                sent.append((t, cmd))
            elif ident == reply_id and direction == "R":
                data = bytes.fromhex(payload)
                if not WHEEL_ENCODERS.crc_ok(data):
                    continue  # a corrupt reply is what the controller rejected too
                reply = WHEEL_ENCODERS.decode(data)
                i = last_by_cycle.get(reply.cycle_echo)
                if i is not None and i not in replies:
                    replies[i] = (t, reply.wheel_count, reply.road_count, reply.sample_time_us)
        except (ValueError, FrameError) as exc:
            raise BadRunFolder(f"{log}: line {n} is not a frame of this rig's DBC ({exc})") from None
    if len(replies) < MIN_REPLIES:
        raise BadRunFolder(f"{log}: {len(replies)} answered BrakeCommands, at least {MIN_REPLIES} needed")
    index = np.array(sorted(replies), dtype=np.int64)
    # What the firmware's times follow, to within far less than SampleTime's wrap: in lockstep
    # the cycles (the firmware's time is theirs; the host's is not), in realtime the host's send
    # stamps: a command the loop sent late, after a stall, is sampled late, by more than half
    # the wrap (4.096 ms) past its cycle.
    if lockstep:
        grid_s = unwrap_cycles([c.cycle_counter for _, c in sent]) * PERIOD_S
    else:
        grid_s = np.array([t for t, _ in sent]) - sent[0][0]
    rows = [replies[i] for i in index]
    sample_us = _unwrap_sample_times(grid_s[index] * 1e6, np.array([r[3] for r in rows]))
    # A command without a reply: placed on that grid between the answered ones around it.
    times = np.interp(grid_s, grid_s[index], sample_us * 1e-6)
    outside = (grid_s < grid_s[index[0]]) | (grid_s > grid_s[index[-1]])
    nearest = np.where(grid_s < grid_s[index[0]], index[0], index[-1])
    times[outside] = times[nearest[outside]] + (grid_s[outside] - grid_s[nearest[outside]])
    return BusRecord(path, program, *thresholds, times - times[0], tuple(c for _, c in sent), index,
                     _unwrap_counts([r[1] for r in rows]), _unwrap_counts([r[2] for r in rows]), not lockstep)


def _run_config(path: Path) -> tuple[str, tuple[float, float, float], bool]:
    cfg_path = path / RUN_CONFIG
    try:
        cfg = yaml.safe_load(cfg_path.read_text())
    except OSError as exc:
        raise BadRunFolder(f"{cfg_path}: {exc.strerror} (a run folder of abs-hil identify has it)") from None
    except yaml.YAMLError:
        raise BadRunFolder(f"{cfg_path}: not YAML") from None
    section, key = PROGRAM_KEY
    experiment = cfg.get(section) if isinstance(cfg, dict) else None
    if not isinstance(experiment, dict):
        raise BadRunFolder(f"{cfg_path}: no experiment section (a run folder of abs-hil identify has one)")
    program = experiment.get(key, "abs")
    if program not in EXPERIMENTS:
        raise BadRunFolder(f"{path}: a run of experiment {program!r}, not an identification experiment "
                           f"({', '.join(EXPERIMENTS)}): record them with abs-hil identify")
    try:
        spin_up, minimum, over = (float(experiment[k]) for k in ("spin_up_speed_kmh", "min_speed_kmh",
                                                                 "overspeed_kmh"))
    except (KeyError, TypeError, ValueError):
        raise BadRunFolder(f"{cfg_path}: experiment thresholds missing or not numbers") from None
    emulator = cfg.get("emulator")
    lockstep = isinstance(emulator, dict) and emulator.get("clock") == "lockstep"  # the run's --clock
    return program, (spin_up, minimum, over), lockstep


def unwrap_cycles(counters: list[int]) -> np.ndarray:
    """The commands' cycle numbers from the first, unwrapped from their CycleCounter."""
    steps = [(b - a) % CYCLE_COUNTER_MODULO for a, b in zip(counters, counters[1:], strict=False)]
    return np.concatenate(([0], np.cumsum(steps, dtype=np.int64)))


def _unwrap_sample_times(nominal_us: np.ndarray, sample_us: np.ndarray) -> np.ndarray:
    """SampleTime (mod SAMPLE_TIME_MODULO_US) made continuous: each step the nominal one, as
    close as SampleTime's own step allows (any difference below half the wrap)."""
    wrap = SAMPLE_TIME_MODULO_US
    nominal = np.diff(nominal_us)
    delta = (np.diff(sample_us) - nominal) % wrap
    steps = nominal + np.where(delta >= wrap // 2, delta - wrap, delta)
    return np.concatenate(([0.0], np.cumsum(np.round(steps)))) + sample_us[0]


def _unwrap_counts(low_bits: list[int]) -> np.ndarray:
    """Counts from the first reply's, unwrapped from their low bits (the shortest way round)."""
    steps = [count_delta(b, a, _COUNT_BITS) for a, b in zip(low_bits, low_bits[1:], strict=False)]
    return np.concatenate(([0], np.cumsum(steps, dtype=np.int64)))
