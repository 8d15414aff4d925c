"""The firmware's C code: generated from the DBC, up to date, warning-free, and byte-identical to Python."""

import random
import shutil
import subprocess

import pytest

from firmware_protocol.codec import CODECS
from firmware_protocol.frames import FirmwareState, Request
from firmware_protocol.generate_c import C_DIR, GENERATED, generate

gcc = shutil.which("gcc")


def test_generated_c_files_are_up_to_date_with_the_dbc(tmp_path):
    generate(tmp_path)
    for name in GENERATED:
        assert (tmp_path / name).read_text() == (C_DIR / name).read_text(), (
            f"{name} is out of date with abs_rig.dbc: run 'python -m firmware_protocol.generate_c'")


@pytest.fixture(scope="module")
def pack_frames(tmp_path_factory, root):
    if gcc is None:
        pytest.skip("gcc is not installed")
    exe = tmp_path_factory.mktemp("c") / "pack_frames"
    result = subprocess.run(
        [gcc, "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", f"-I{C_DIR}", "-o", str(exe),
         str(root / "tests/c/pack_frames.c"), str(C_DIR / "abs_rig.c"), str(C_DIR / "abs_rig_e2e.c"), "-lm"],
        capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return exe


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
                 rng.random(), rng.random(), rng.randrange(4096))
            yield f"RigStatus {counter} {' '.join(repr(x) for x in v)}", \
                CODECS["RigStatus"].frame_type(FirmwareState(v[0]), *v[1:], counter=counter)
        elif k == 3:
            v = tuple(rng.randrange(65536) for _ in range(3))
            yield f"RigTiming {counter} {' '.join(map(str, v))}", CODECS["RigTiming"].frame_type(*v, counter=counter)
        else:
            v = tuple(rng.uniform(0, 409.5) for _ in range(3)) + (rng.random(),)
            yield f"RigThresholds {counter} {' '.join(repr(x) for x in v)}", \
                CODECS["RigThresholds"].frame_type(*v, counter=counter)


def test_c_and_python_pack_the_same_bytes(pack_frames):
    cases = list(random_frames(random.Random(20261213), 2000))
    result = subprocess.run([str(pack_frames)], input="\n".join(line for line, _ in cases) + "\n",
                            capture_output=True, text=True, check=True)
    lines = result.stdout.split()
    assert len(lines) == len(cases)
    for (line, frame), c_hex in zip(cases, lines):
        codec = CODECS[type(frame).__name__]
        assert codec.encode(frame).hex() == c_hex, line
