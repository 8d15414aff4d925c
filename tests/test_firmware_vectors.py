"""The C firmware core as a standalone program built with -fsanitize=address,undefined,
fed hypothesis-made streams (tests/firmware_streams.py) as text: every answer and state
equal to the Python core's, and no finding (a frame buffer is exactly its length on the
heap, so a read past it is one). And the image for a board builds warning-free and says
its flash and RAM (make firmware-arm)."""

import re
import shutil
import subprocess

import pytest
from hypothesis import HealthCheck, given, settings

from rig_sim.firmware_c import HEADERS, INCLUDE_DIRS, SOURCES
from rig_sim.firmware_core import FirmwareCore

from firmware_streams import events, streams
from helpers import ROOT

gcc = shutil.which("gcc")


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    if gcc is None:
        pytest.skip("gcc is not installed")
    exe = tmp_path_factory.mktemp("fw") / "replay_vectors"
    built = subprocess.run([gcc, "-std=c11", "-g", "-O1", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
                            "-Wall", "-Wextra", "-Wpedantic", "-Werror", *(f"-I{d}" for d in INCLUDE_DIRS), "-o",
                            str(exe), str(ROOT / "tests/c/replay_vectors.c"), *map(str, SOURCES)],
                           capture_output=True, text=True)
    assert built.returncode == 0, built.stderr
    assert HEADERS  # the same files the emulator's library is built from
    return exe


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


def test_the_c_core_under_the_sanitizers_answers_as_the_python_one(replay):
    @settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                     HealthCheck.data_too_large])
    @given(streams())
    def one(stream):
        text, expected = as_text(stream)
        got = subprocess.run([str(replay)], input=text, capture_output=True, text=True, timeout=60)
        assert got.returncode == 0 and not got.stderr, got.stderr[-2000:]
        lines = got.stdout.splitlines()
        assert len(lines) == len(expected)
        for n, (a, b) in enumerate(zip(lines, expected, strict=True)):
            assert a == b, f"call {n}: C {a}\nPython {b}"

    one()


def test_the_board_image_builds_warning_free_and_says_its_flash_and_ram():
    if shutil.which("arm-none-eabi-gcc") is None:
        pytest.skip("gcc-arm-none-eabi is not installed (make test installs it when root)")
    built = subprocess.run(["make", "--no-print-directory", "firmware-arm"], cwd=ROOT, capture_output=True, text=True,
                           timeout=300)
    assert built.returncode == 0, built.stdout[-2000:] + built.stderr[-2000:]
    said = re.search(r"flash (\d+) bytes .* RAM (\d+) bytes", built.stdout)
    assert said, built.stdout[-1000:]
    flash, ram = map(int, said.groups())
    # Measured 3528 and 192 bytes (2026-12-22): the core is small; far inside the board's 512 KiB and 128 KiB
    assert 1000 < flash < 32 * 1024 and 100 < ram < 4 * 1024
    assert (ROOT / "firmware/build/abs_rig_fw.bin").stat().st_size == flash
