"""The firmware's C code: generated from the DBC, up to date, warning-free, byte-identical to
Python, and its receiver checks (sequence, stale commands) classifying as Python does."""

import random
import re
import shutil
import subprocess

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_protocol.codec import CODECS
from firmware_protocol.contract import cycle_is_newer
from firmware_protocol.e2e import E2EChecker
from firmware_protocol.frames import FirmwareState, Request
from firmware_protocol.generate_c import C_DIR, FIRMWARE_CODEC_DIR, FIRMWARE_GENERATED, GENERATED, generate

gcc = shutil.which("gcc")


def test_generated_c_files_are_up_to_date_with_the_dbc(tmp_path):
    generate(tmp_path)
    for name in GENERATED:
        assert (tmp_path / name).read_text() == (C_DIR / name).read_text(), (
            f"{name} is out of date with abs_rig.dbc: run 'python -m firmware_protocol.generate_c'")
    generate(tmp_path / "fw", floating_point=False)
    for name in FIRMWARE_GENERATED:
        text = (tmp_path / "fw" / name).read_text()
        assert text == (FIRMWARE_CODEC_DIR / name).read_text(), (
            f"firmware/codec/{name} is out of date with abs_rig.dbc: run 'python -m firmware_protocol.generate_c'")
        # No scaled encode or decode: raw integers only (cantools still declares its unused
        # is_in_phys_range(double) checks, which a board's link drops with --gc-sections)
        assert not re.search(r"^\S.*_(en|de)code\(", text, re.MULTILINE)


def compile_driver(tmp_path_factory, root, driver: str, *sources: str):
    """A test driver from tests/c with the firmware's C files, warnings as errors."""
    if gcc is None:
        pytest.skip("gcc is not installed")
    exe = tmp_path_factory.mktemp("c") / driver
    result = subprocess.run(
        [gcc, "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", f"-I{C_DIR}", "-o", str(exe),
         str(root / f"tests/c/{driver}.c"), *(str(C_DIR / name) for name in sources), "-lm"],
        capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return exe


@pytest.fixture(scope="module")
def pack_frames(tmp_path_factory, root):
    return compile_driver(tmp_path_factory, root, "pack_frames", "abs_rig.c", "abs_rig_e2e.c")


def random_frames(rng, n):
    """(line for the C driver, Python frame) pairs over the signals' ranges."""
    for _ in range(n):
        k = rng.randrange(5)
        counter = rng.randrange(15)
        if k == 0:
            v = (rng.randrange(6), rng.randrange(4096), rng.random(), rng.random())
            yield f"BrakeCommand {counter} {v[0]} {v[1]} {v[2]!r} {v[3]!r}", \
                CODECS["BrakeCommand"].frame_type(Request(v[0]), *v[1:], counter=counter)
        elif k == 1:
            v = (rng.randrange(4096), rng.randrange(16384), rng.randrange(16384), rng.randrange(4096))
            yield f"WheelEncoders {counter} {' '.join(map(str, v))}", \
                CODECS["WheelEncoders"].frame_type(*v, counter=counter)
        elif k == 2:
            v = (rng.randrange(6), *(rng.randrange(2) for _ in range(4)), rng.randrange(256),
                 rng.random(), rng.random(), rng.randrange(65536))
            yield f"RigStatus {counter} {' '.join(repr(x) for x in v)}", \
                CODECS["RigStatus"].frame_type(FirmwareState(v[0]), *v[1:], counter=counter)
        elif k == 3:
            v = tuple(rng.randrange(4096) for _ in range(3)) + (rng.randrange(65536),)
            yield f"RigTiming {counter} {' '.join(map(str, v))}", CODECS["RigTiming"].frame_type(*v, counter=counter)
        else:
            v = (rng.randrange(4096), *(rng.uniform(0, 409.2) for _ in range(3)), rng.random())
            yield f"RigThresholds {counter} {' '.join(repr(x) for x in v)}", \
                CODECS["RigThresholds"].frame_type(*v, counter=counter)


def test_c_and_python_pack_the_same_bytes(pack_frames):
    cases = list(random_frames(random.Random(20261213), 2000))
    result = subprocess.run([str(pack_frames)], input="\n".join(line for line, _ in cases) + "\n",
                            capture_output=True, text=True, check=True)
    lines = result.stdout.split()
    assert len(lines) == len(cases)
    for (line, frame), c_hex in zip(cases, lines, strict=False):
        codec = CODECS[type(frame).__name__]
        assert codec.encode(frame).hex() == c_hex, line


@pytest.fixture(scope="module")
def check_sequence(tmp_path_factory, root):
    return compile_driver(tmp_path_factory, root, "check_sequence", "abs_rig_e2e.c")


@st.composite
def frame_streams(draw):
    """(counter, crc_ok, cycle or -1) as a receiver sees them: in order, lost, replayed,
    corrupted, from a restarted sender, with the counter 15 no sender sends."""
    with_cycle = draw(st.booleans())
    k, sent, frames = draw(st.integers(0, 4095)), [], []
    for op in draw(st.lists(st.sampled_from(["next"] * 6 + ["lost", "replay", "corrupt", "restart", "counter15"]),
                            max_size=120)):
        if op == "replay" and sent:
            frames.append(draw(st.sampled_from(sent)))
            continue
        if op == "counter15":
            frames.append((15, 1, -1))
            continue
        k = draw(st.integers(0, 4095)) if op == "restart" else k + (draw(st.integers(2, 20)) if op == "lost" else 1)
        frame = (k % 15, int(op != "corrupt"), k % 4096 if with_cycle else -1)
        frames.append(frame)
        sent.append(frame)
    return frames


def python_statuses(frames, max_delta):
    checker, last, out = E2EChecker(max_delta), None, []
    for counter, crc_ok, cycle in frames:
        if crc_ok and cycle >= 0 and last is not None and not cycle_is_newer(cycle, last):
            out.append("STALE")
            continue
        status = checker.check(counter, bool(crc_ok), fresh=bool(crc_ok) and cycle >= 0)
        if cycle >= 0 and status.usable:
            last = cycle
        out.append(status.name)
    return out


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames=frame_streams(), max_delta=st.sampled_from([2, 3]))
def test_c_and_python_receivers_classify_every_frame_alike(check_sequence, frames, max_delta):
    result = subprocess.run([str(check_sequence), str(max_delta)], capture_output=True, text=True, check=True,
                            input="".join(f"{c} {ok} {cycle}\n" for c, ok, cycle in frames))
    assert result.stdout.split() == python_statuses(frames, max_delta)
