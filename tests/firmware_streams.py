"""Streams of what a firmware core sees (frames, ticks, counters, its clock), made by
hypothesis, and a driver that feeds one stream to a core and records every answer.

Shared by the differential test (tests/test_firmware_core_diff.py), the recorded vectors
(firmware/test/vectors.txt, replayed by firmware/test/replay_vectors.c on x86-64 under the
sanitizers and on an emulated Cortex-M) and the firmware's fault rows.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from hypothesis import strategies as st

from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS
from firmware_protocol.contract import FirmwareLimits
from firmware_protocol.e2e import COUNTER_MODULO
from firmware_protocol.frames import Request
from rig_sim.firmware_core import FirmwareCore

U32 = 0xFFFFFFFF
TICK_US = 1000


@dataclass(frozen=True)
class Segment:
    ticks: int               # how long it lasts
    road_per_tick: int       # road counts a tick (the speed; 0 standing, above the trip possible)
    wheel_per_tick: int
    request: int             # 0..15: 6..15 are not requests (refused, counted)
    brake_raw: int           # 0..4095: above the clamp too
    drive_raw: int
    every: int               # a command every this many ticks (0: none: the controller is silent)
    offset_us: int           # when in the tick it arrives
    fault: str               # what happens to the commands in it


FAULTS = ("none", "lost", "late", "duplicate", "corrupt", "replay", "length", "long", "other_id", "counter_jump",
          "cycle_jump", "counter_stuck")
# IDs of frames that are not BrakeCommand: the rig's own, below and above 0x100, the largest 11-bit and 29-bit ones
OTHER_IDS = (RIG_STATUS.frame_id, 0x000, 0x0FF, 0x101, 0x7FF, 0x1FFFFFFF)


@dataclass(frozen=True)
class Stream:
    limits: FirmwareLimits
    t0_us: int
    wheel0: int
    road0: int
    segments: tuple[Segment, ...]


def braking_run(limits: FirmwareLimits) -> list[Segment]:
    """RESET, spin up past the threshold, brake down through the minimum speed, stand: STOPPED."""
    spin = -(-limits.spin_up_counts // 10) + 1
    low = max(limits.min_speed_counts // 10 - 1, 0)
    return [Segment(20, 0, 0, int(Request.RESET), 0, 0, 1, 300, "none"),
            Segment(40, spin, spin, int(Request.SPIN_UP), 0, 4095, 1, 300, "none"),
            Segment(60, (spin + low) // 2, (spin + low) // 3, int(Request.BRAKE), 3000, 0, 1, 300, "none"),
            Segment(30, low, low, int(Request.BRAKE), 4095, 0, 1, 300, "none"),
            Segment(520, 0, 0, int(Request.FULL_BRAKE), 4095, 0, 1, 300, "none")]


def covering_stream() -> Stream:
    """One stream that reaches every rule, whatever hypothesis draws: a whole braking run,
    then each fault, a trip, a silence past the watchdog, an undefined Request, the clock
    wrapping. The differential test runs it first; its coverage check holds by it."""
    lim = FirmwareLimits(300, 50, 600, 2866, 0, 0, 0, 0)
    brake = int(Request.BRAKE)
    # cycle_jump last: after it every command is stale until a silence starts a new session
    order = sorted(FAULTS, key=lambda fault: fault == "cycle_jump")
    faults = [Segment(12, 0, 0, brake, 4095, 0, 1, 200 + 11 * i, fault) for i, fault in enumerate(order)]
    return Stream(lim, U32 - 5_000_000, 0, U32 - 100_000, (
        *braking_run(lim),
        Segment(10, 0, 0, int(Request.RESET), 0, 0, 1, 300, "none"),
        Segment(30, 0, 0, int(Request.SPIN_UP), 0, 4095, 1, 300, "none"),
        *faults,
        Segment(20, 0, 0, 9, 0, 0, 1, 300, "none"),                # Requests 6..15 are not requests
        Segment(60, 0, 0, int(Request.SPIN_UP), 0, 4095, 0, 0, "none"),  # silent: the watchdog
        Segment(10, 0, 0, int(Request.RESET), 0, 0, 1, 300, "none"),
        Segment(30, 70, 70, int(Request.SPIN_UP), 0, 4095, 1, 300, "none"),  # above the trip
        Segment(5200, 0, 0, int(Request.IDLE), 0, 0, 1, 300, "none"),  # the clock wraps
    ))


@st.composite
def limits(draw: st.DrawFn) -> FirmwareLimits:
    minimum = draw(st.integers(1, 300))
    spin_up = draw(st.integers(minimum + 1, 1500))
    over = draw(st.integers(spin_up, 2000))
    clamp = draw(st.integers(0, 4095))
    return FirmwareLimits(spin_up, minimum, over, clamp, draw(st.integers(0, 1023)), draw(st.integers(0, 1023)),
                          draw(st.integers(0, 1023)), draw(st.integers(0, 1023)))


@st.composite
def segments(draw: st.DrawFn) -> Segment:
    return Segment(
        ticks=draw(st.integers(1, 120)),
        # 0 standing; a few counts back (a wheel rocking at rest, or turning backwards); up to the trip and beyond
        road_per_tick=draw(st.one_of(st.just(0), st.integers(-5, 250), st.integers(-250, 0))),
        wheel_per_tick=draw(st.integers(-250, 250)),
        request=draw(st.one_of(st.sampled_from([int(r) for r in Request]), st.integers(0, 15))),
        brake_raw=draw(st.integers(0, 4095)),
        drive_raw=draw(st.integers(0, 4095)),
        every=draw(st.sampled_from((1, 1, 1, 2, 7, 0))),
        offset_us=draw(st.integers(0, 999)),
        fault=draw(st.sampled_from(FAULTS)))


@st.composite
def streams(draw: st.DrawFn) -> Stream:
    lim = draw(limits())
    body = draw(st.lists(segments(), min_size=1, max_size=10))
    if draw(st.booleans()):  # a whole braking run, then whatever else
        body = braking_run(lim) + body
    near_wrap = st.integers(U32 - 5_000_000, U32)
    return Stream(lim, draw(st.one_of(st.integers(0, U32), near_wrap)), draw(st.integers(0, U32)),
                  draw(st.one_of(st.integers(0, U32), near_wrap)), tuple(body))


Event = tuple  # ("tick", t_us, wheel, road) | ("frame", id, data or None, t_us, wheel, road) | ("delay", us)


def events(stream: Stream) -> Iterator[Event]:
    """The stream in time order: each tick, then the frames that arrive before the next."""
    t, wheel, road = stream.t0_us, stream.wheel0, stream.road0
    counter = cycle = 0
    sent: list[bytes] = []
    k = 0
    for seg in stream.segments:
        for i in range(seg.ticks):
            k += 1
            t = (t + TICK_US) & U32
            wheel = (wheel + seg.wheel_per_tick) & U32
            road = (road + seg.road_per_tick) & U32
            yield ("tick", t, wheel, road)
            if not seg.every or i % seg.every:
                continue
            cycle = (cycle + 1) % 4096
            fault = seg.fault if i % 3 == 0 else "none"  # a fault on every third command of the segment
            if fault == "cycle_jump":
                cycle = (cycle + 1000) % 4096  # far ahead: stale to the firmware
            raw = (seg.request, cycle, seg.brake_raw, seg.drive_raw, counter, 0)
            if fault == "counter_jump":
                counter = (counter + 5) % COUNTER_MODULO
            if fault != "counter_stuck":  # stuck: the next command carries the same counter (REPEATED)
                counter = (counter + 1) % COUNTER_MODULO
            data = BRAKE_COMMAND.pack_raw(raw)
            sent.append(data)
            arrive = (t + seg.offset_us) & U32
            late = (t + TICK_US + seg.offset_us) & U32  # after the next tick: delivered with it, in order
            if fault == "lost":
                continue
            if fault == "corrupt":
                data = bytes((data[0], data[1] ^ 0x10, *data[2:]))
            elif fault == "length":
                data = data[: 1 + seg.offset_us % 7] if seg.offset_us % 9 else b""
            elif fault == "long":  # more than a classic frame holds: refused whole, never read as 8
                data = data + bytes(1 + seg.offset_us % 8)
            elif fault == "replay" and len(sent) > 3:
                data = sent[-1 - (seg.offset_us % (len(sent) - 1))]
            frame_id = OTHER_IDS[seg.offset_us % len(OTHER_IDS)] if fault == "other_id" else BRAKE_COMMAND.frame_id
            if fault == "late":  # it comes after the next tick, which then runs first
                t = (t + TICK_US) & U32
                wheel = (wheel + seg.wheel_per_tick) & U32
                road = (road + seg.road_per_tick) & U32
                yield ("tick", t, wheel, road)
                yield ("frame", frame_id, data, late, wheel, road)
                continue
            yield ("frame", frame_id, None if fault == "length" and not data else data, arrive, wheel, road)
            yield ("delay", (seg.offset_us * 7) % 400)
            if fault == "duplicate":
                yield ("frame", frame_id, data, arrive, wheel, road)


def drive(core: object, stream: Stream) -> Iterator[tuple[Event, tuple, tuple]]:
    """Each event with the core's answer and its state after it."""
    for ev in events(stream):
        if ev[0] == "tick":
            out = core.tick(*ev[1:])  # type: ignore[attr-defined]
        elif ev[0] == "frame":
            out = core.on_frame(*ev[1:])  # type: ignore[attr-defined]
        else:
            core.note_reply_delay(ev[1])  # type: ignore[attr-defined]
            out = None
        yield ev, (tuple(out) if out is not None else ()), core.snapshot()  # type: ignore[attr-defined]


def as_text(stream) -> tuple[str, list[str]]:
    """The stream as the harness reads it, and the Python core's answers as it prints them."""
    lim = stream.limits
    lines = ["L " + " ".join(str(getattr(lim, f)) for f in lim.__dataclass_fields__)]
    expected = []
    py = FirmwareCore(lim)
    for ev in events(stream):
        if ev[0] == "tick":
            lines.append("T %d %d %d" % ev[1:])
            out = py.tick(*ev[1:])
        elif ev[0] == "frame":
            _, frame_id, data, t, wheel, road = ev
            lines.append(f"F {frame_id} {0 if data is None else len(data)} {data.hex() if data else '-'} {t} {wheel} "
                         f"{road}")
            out = py.on_frame(*ev[1:])
        else:
            lines.append(f"D {ev[1]}")
            py.note_reply_delay(ev[1])
            continue
        frames = "".join(f" {i:x}:{d.hex()}" for i, d in out.frames)
        expected.append(f"O {out.brake_pwm} {out.drive_pwm} {int(out.state)}{frames} S "
                        + " ".join(map(str, py.snapshot())))
    return "\n".join(lines) + "\n", expected


def record_vectors(path: Path, n: int, derandomize: bool = False) -> list[str]:
    """n hypothesis-made streams written to one file as the C harness reads them (streams
    apart by a "#" line); returns the Python core's answers as the harness prints them."""
    from hypothesis import HealthCheck, given, settings

    texts, expected = [], []

    @settings(max_examples=n, deadline=None, database=None, derandomize=derandomize,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(streams())
    def record(stream: Stream) -> None:
        text, answers = as_text(stream)
        texts.append(text)
        expected.append(answers)

    record()
    path.write_text("#\n".join(texts))
    return [line for i, answers in enumerate(expected) for line in ((["#"] if i else []) + answers)]
