"""Random traffic on the bus for a whole run: random IDs, lengths and payloads, and stale
replays of real frames of any age, with valid CRCs, driven by hypothesis. No crash,
every injected frame counted by whichever side it reached, and the run's result
unchanged: in lockstep the controller sends exactly the commands of a clean run."""

import collections
import itertools
import json
import subprocess
import threading
import time
from dataclasses import dataclass

import can
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from firmware_protocol.bus import BusConfig, open_bus
from firmware_protocol.codec import BRAKE_COMMAND, CODECS, RIG_STATUS, WHEEL_ENCODERS
from firmware_protocol.frames import FirmwareState

from helpers import BIN, ROOT, free_port, hil_config, record_fault, run_cli

CONTRACT = {c.frame_id: c for c in CODECS.values()}
RIG_IDS = sorted(set(CONTRACT) - {BRAKE_COMMAND.frame_id})
# Every frame carries a cycle number, a time or a sequence (README: stale frames): a replay
# of any age is caught, BrakeCommand's up to 3995 cycles, WheelEncoders' but for whole
# wraps of 4096, the slower frames' far beyond the 4000 frames replayed here. Older than
# the run, a slower frame is rebuilt as the firmware sent it then: its freshness signal
# and counter wound back by its age. In lockstep on a loaded machine the injector's view
# lags the rig's by up to hundreds of cycles (two CI runs: a replay meant 2000 old arrived
# 2410 old), so the commands replayed stay well inside the firmware's horizon.
MAX_AGE = {BRAKE_COMMAND.frame_id: 3000, WHEEL_ENCODERS.frame_id: 2000}
SLOWER_MAX_AGE = 4000
POSITION = {BRAKE_COMMAND.frame_id: ("cycle_counter", 4096), WHEEL_ENCODERS.frame_id: ("cycle_echo", 4096)}


@dataclass(frozen=True)
class Garbage:
    frame_id: int
    extended: bool
    data: bytes

    def valid_looking(self) -> bool:
        """A frame of the contract with a CRC that holds is a forgery, not garbage."""
        codec = CONTRACT.get(self.frame_id)
        return (not self.extended and codec is not None and len(self.data) == codec.length
                and codec.crc_ok(self.data))


@dataclass(frozen=True)
class Stale:
    frame_id: int
    age: int  # replay the genuine frame of this ID seen this many frames ago


garbage = st.builds(Garbage, frame_id=st.one_of(st.integers(0, 0x7FF), st.sampled_from(sorted(CONTRACT))),
                    extended=st.booleans(), data=st.binary(max_size=8)).filter(lambda g: not g.valid_looking())
# A well-formed BrakeCommand that the controller did not send is a second controller, a fault
# of its own (tests/test_faults_two_on_one_bus.py): the stale replays are the rig's frames.
stale = st.sampled_from(RIG_IDS).flatmap(
    lambda fid: st.builds(Stale, frame_id=st.just(fid), age=st.integers(1, MAX_AGE.get(fid, SLOWER_MAX_AGE))))
traffic = st.lists(st.one_of(garbage, stale), min_size=50, max_size=300)


class Injector(threading.Thread):
    """Joins the run's bus, remembers the genuine frames and sends the planned traffic
    over and over, one frame every `gap_s`, from the first reply until the firmware
    reports FULL_BRAKE (so that every frame is read before the controller stops). Before
    each frame it reads all that is queued, so a replay's age is judged on the newest
    frames even when the machine is loaded."""

    def __init__(self, port: int, plan: list, gap_s: float = 0.002):
        super().__init__(daemon=True)
        self.bus = open_bus(BusConfig(port=port))
        self.plan, self.gap_s = plan, gap_s
        self.history = collections.defaultdict(lambda: collections.deque(maxlen=2100))
        self.position: dict[int, int] = {}  # the newest genuine frame's cycle, time or sequence, per stream
        self.sent = collections.Counter()
        self.slower_ages: list[int] = []  # the ages of the slower frames' replays sent
        self.stop = threading.Event()
        self.started = self.saw_full_brake = False
        self._echoes: collections.deque = collections.deque()  # (sent at, id, data): the bus echoes ours

    def run(self):
        pending = itertools.cycle(self.plan)
        next_at = 0.0
        try:
            while not self.stop.is_set() and not self.saw_full_brake:
                self._take(self.bus.recv(0.0005))
                now = time.monotonic()
                if not self.started or now < next_at:
                    continue
                while self._take(self.bus.recv(0.0)):
                    pass  # everything queued first: a replay's age is judged on the newest frames
                next_at = now + self.gap_s
                item = next(pending)
                frame = self._frame(item)
                if frame is not None:
                    self.bus.send(frame)
                    self._echoes.append((time.monotonic(), frame.arbitration_id, bytes(frame.data)))
                    self.sent[self._kind(frame, item)] += 1
        finally:
            self.bus.shutdown()

    def _take(self, msg: can.Message | None) -> bool:
        """Note one frame read from the bus; False when there was none."""
        if msg is None:
            return False
        now = time.monotonic()
        while self._echoes and now - self._echoes[0][0] > 0.5:
            self._echoes.popleft()
        key = (msg.arbitration_id, bytes(msg.data))
        echo = next((e for e in self._echoes if e[1:] == key), None)
        if echo is not None:
            self._echoes.remove(echo)
        elif not msg.is_extended_id and msg.arbitration_id in CONTRACT and self._advances(msg.arbitration_id, key[1]):
            self.history[msg.arbitration_id].append(key[1])
            self.started = self.started or msg.arbitration_id == WHEEL_ENCODERS.frame_id
            if msg.arbitration_id == RIG_STATUS.frame_id and RIG_STATUS.crc_ok(key[1]):
                state = RIG_STATUS.decode(key[1]).state
                self.saw_full_brake = state in (FirmwareState.FULL_BRAKE, FirmwareState.STOPPED)
        return True

    def _advances(self, frame_id: int, data: bytes) -> bool:
        """A genuine frame moves its stream's cycle number, time or sequence forward. An echo
        of our own replay that the echo filter missed (a loaded machine) never does; kept, a
        replay of it could be older than the firmware's 3995-cycle horizon for commands,
        which it takes as new (README: stale frames)."""
        codec = CONTRACT[frame_id]
        if len(data) != codec.length or not codec.crc_ok(data):
            return False
        field, modulo = POSITION.get(frame_id) or (codec.freshness.field, codec.freshness.modulo)
        value = getattr(codec.decode(data), field)
        last = self.position.get(frame_id)
        if last is not None and not 0 < (value - last) % modulo < modulo // 2:
            return False
        self.position[frame_id] = value
        return True

    def _frame(self, item) -> can.Message | None:
        if isinstance(item, Garbage):
            return can.Message(arbitration_id=item.frame_id, is_extended_id=item.extended, data=item.data)
        seen = self.history[item.frame_id]
        if len(seen) > item.age:
            old = seen[-1 - item.age]
        elif item.frame_id in MAX_AGE or not seen:
            return None
        else:
            old = wound_back(CONTRACT[item.frame_id], seen[-1], item.age)
        if item.frame_id not in MAX_AGE:
            self.slower_ages.append(item.age)
        return can.Message(arbitration_id=item.frame_id, is_extended_id=False, data=old)

    @staticmethod
    def _kind(frame: can.Message, item) -> str:
        """Which side counts it: the rig counts BrakeCommand frames, the controller the rig's."""
        if frame.is_extended_id or frame.arbitration_id not in CONTRACT:
            return "foreign"
        side = "to_rig" if frame.arbitration_id == BRAKE_COMMAND.frame_id else "to_controller"
        return f"{side}_{'stale' if isinstance(item, Stale) else 'garbage'}"


def wound_back(codec, data: bytes, age: int) -> bytes:
    """The frame of this stream its sender sent `age` frames before `data`."""
    frame, rule = codec.decode(data), codec.freshness
    per_frame = round(codec.cycle_time_s * 1000) if rule.field.endswith("_ms") else 1
    value = (getattr(frame, rule.field) - age * per_frame) % rule.modulo
    return codec.encode(frame._replace(**{rule.field: value}), (frame.counter - age) % 15)


def lockstep_run(tmp_path, plan=None):
    port = free_port()
    cfg = hil_config(tmp_path, port)
    out = tmp_path / "run"
    injector = Injector(port, plan) if plan is not None else None
    if injector:
        injector.start()
    result = subprocess.run([str(BIN / "abs-hil"), "run", "--config", str(cfg), "--clock", "lockstep", "--quiet",
                             "--rerun", "off", "--out", str(out)], cwd=ROOT, capture_output=True, text=True,
                            timeout=120)
    if injector:
        injector.stop.set()
        injector.join(5)
    commands = [bytes(m.data) for m in can.CanutilsLogReader(str(out / "can.log"))
                if m.arbitration_id == BRAKE_COMMAND.frame_id and not m.is_rx]
    summary = json.loads((out / "summary.json").read_text())
    emulator = json.loads((out / "emulator.json").read_text())
    return result, commands, summary, emulator, injector, out


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory):
    result, commands, summary, emulator, _, _ = lockstep_run(tmp_path_factory.mktemp("clean"))
    assert result.returncode == 0 and summary["frames"]["bad_frames"] == 0, result.stderr
    return commands, summary


examples = []


@settings(max_examples=4, deadline=None, derandomize=True, phases=[Phase.generate],  # each example is a run
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                 HealthCheck.function_scoped_fixture])
@given(plan=traffic)
@pytest.mark.slow
def test_random_traffic_for_a_whole_run_changes_nothing_and_is_all_counted(tmp_path_factory, clean_run, plan):
    clean_commands, clean = clean_run
    result, commands, s, emulator, injector, out = lockstep_run(tmp_path_factory.mktemp("traffic"), plan)
    sent = injector.sent
    assert result.returncode == 0, result.stderr       # no crash, the run completed
    assert injector.saw_full_brake and sum(sent.values()) >= 150  # spin-up and braking took place in traffic
    frames = s["frames"]
    print(json.dumps({"sent": sent, "controller": frames, "rig": emulator["brake_command_rx"],
                      "rig_other": emulator["other_frames"]}))
    # Every injected frame is counted by the side that reads it, as foreign or rejected.
    assert frames["foreign_frames"] == sent["foreign"]
    assert frames["bad_frames"] == sent["to_controller_garbage"] + sent["to_controller_stale"]
    rig_rx = emulator["brake_command_rx"]
    rig_rejected = sum(v for k, v in rig_rx.items() if k not in ("OK", "OK_SOME_LOST", "NO_NEW_DATA"))
    assert rig_rejected == sent["to_rig_garbage"] + sent["to_rig_stale"]
    assert emulator["other_frames"] == sent["foreign"]
    # ... and none of it changed what the controller did.
    assert s["result"] == clean["result"] == "STOPPED"
    assert commands == clean_commands
    replay = run_cli("abs-hil", "replay", str(out))  # the recording, garbage and all, replays bit for bit
    assert replay.returncode == 0, replay.stdout + replay.stderr
    examples.append((sum(sent.values()), dict(sent), frames["bad_frames"], rig_rejected, injector.slower_ages))
    total = [sum(e[0] for e in examples), sum(e[2] for e in examples), sum(e[3] for e in examples)]
    stale_sent = sum(e[1].get("to_controller_stale", 0) + e[1].get("to_rig_stale", 0) for e in examples)
    slower = [age for e in examples for age in e[4]]
    record_fault("traffic", "random traffic for a whole run (hypothesis, lockstep)",
                 "no crash, every bad frame counted, the result unchanged",
                 f"{len(examples)} runs, {total[0]} frames injected ({stale_sent} stale replays with valid CRCs, "
                 f"{len(slower)} of them 10 ms and 100 ms frames {min(slower, default=0)}-{max(slower, default=0)} "
                 "frames old); "
                 f"{total[1]} rejected by the controller, {total[2]} by the rig, the rest counted as foreign; "
                 "every command identical to the clean run, and replayed bit for bit", frames=total[0])
