"""Hypothesis-made streams (tests/firmware_streams.py) recorded once to a file and replayed
by a standalone C harness (tests/c/replay_vectors.c) on x86-64 under
-fsanitize=address,undefined, and on an emulated Cortex-M4 (qemu-system-arm mps2-an386,
semihosting): both print the Python core's answers and state, byte for byte, with no
sanitizer finding (a frame buffer is exactly its length on the heap, so a read past it is
one). And the image for a board builds warning-free and says its flash and RAM."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rig_sim.firmware_c import HEADERS, INCLUDE_DIRS, SOURCES

from firmware_streams import record_vectors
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


RECORDED_STREAMS = 150
ARM_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-std=c11", "-O2", "-Wall",
             "-Wextra", "-Wpedantic", "-Werror", "--specs=rdimon.specs")


@pytest.fixture(scope="module")
def vectors(tmp_path_factory):
    """RECORDED_STREAMS hypothesis-made streams, recorded once to a file, with the Python
    core's answers: what both C builds must print."""
    path = tmp_path_factory.mktemp("vectors") / "vectors.txt"
    return path, record_vectors(path, RECORDED_STREAMS)


def compare(got: list[str], expected: list[str], what: str) -> None:
    assert len(got) == len(expected), f"{what}: {len(got)} answers, Python {len(expected)}"
    for n, (a, b) in enumerate(zip(got, expected, strict=True)):
        assert a == b, f"{what}, answer {n} (stream {got[:n].count('#')}): {a}\nPython {b}"


def test_the_recorded_vectors_give_pythons_answers_on_x86_64_under_the_sanitizers(replay, vectors):
    path, expected = vectors
    out = path.with_name("x86_64.txt")
    got = subprocess.run([str(replay), str(path), str(out)], capture_output=True, text=True, timeout=300)
    assert got.returncode == 0 and not got.stderr, got.stderr[-2000:]  # no sanitizer finding
    compare(out.read_text().splitlines(), expected, "x86-64")


def test_the_recorded_vectors_give_the_same_bytes_on_an_emulated_cortex_m4(vectors, replay):
    missing = [tool for tool in ("arm-none-eabi-gcc", "qemu-system-arm") if shutil.which(tool) is None]
    if missing or not Path("/usr/lib/arm-none-eabi/newlib").is_dir():
        pytest.skip(f"{', '.join(missing) or 'libnewlib-arm-none-eabi'} not installed (make test installs them "
                    "when root)")
    path, expected = vectors
    elf = path.with_name("replay_vectors.elf")
    built = subprocess.run(["arm-none-eabi-gcc", *ARM_FLAGS, *(f"-I{d}" for d in INCLUDE_DIRS), "-T",
                            str(ROOT / "tests/c/mps2_an386.ld"), "-o", str(elf), str(ROOT / "tests/c/mps2_vectors.c"),
                            str(ROOT / "tests/c/replay_vectors.c"), *map(str, SOURCES)], capture_output=True, text=True)
    assert built.returncode == 0, built.stderr
    # system mode, semihosting: the harness opens both files on the host (qemu's working directory)
    ran = subprocess.run(["qemu-system-arm", "-M", "mps2-an386", "-nographic", "-monitor", "none", "-serial", "none",
                          "-semihosting-config", "enable=on,target=native,arg=replay,arg=vectors.txt,arg=arm.txt",
                          "-kernel", str(elf)], cwd=path.parent, capture_output=True, text=True, timeout=900)
    assert ran.returncode == 0, ran.stderr[-2000:]
    arm = path.with_name("arm.txt").read_text()
    compare(arm.splitlines(), expected, "Cortex-M4 (qemu mps2-an386)")
    x86 = path.with_name("x86_64.txt")
    if x86.exists():  # written by the x86-64 test in this session: byte for byte the same file
        assert arm == x86.read_text()
    print(f"{RECORDED_STREAMS} streams, {len(expected)} answers: the same on x86-64 and the emulated Cortex-M4")


def test_the_c_core_refuses_null_arguments_and_limits_out_of_order_without_a_write(tmp_path):
    if gcc is None:
        pytest.skip("gcc is not installed")
    exe = tmp_path / "core_edges"
    built = subprocess.run([gcc, "-std=c11", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-Wall",
                            "-Wextra", "-Wpedantic", "-Werror", *(f"-I{d}" for d in INCLUDE_DIRS), "-o", str(exe),
                            str(ROOT / "tests/c/core_edges.c"), *map(str, SOURCES)], capture_output=True, text=True)
    assert built.returncode == 0, built.stderr
    ran = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert ran.returncode == 0 and not ran.stderr, f"check {ran.returncode} of tests/c/core_edges.c failed {ran.stderr}"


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


def test_the_limits_header_is_the_configs_limits_and_a_bad_config_writes_nothing(tmp_path):
    from firmware_protocol.contract import RIG_DUTY_CLAMP
    from rig_sim.config import EmulatorConfig, RigConfig

    out = tmp_path / "limits.h"
    made = subprocess.run([sys.executable, "-m", "rig_sim.firmware_limits", "-o", str(out)], cwd=ROOT,
                          capture_output=True, text=True)
    assert made.returncode == 0, made.stderr
    limits = EmulatorConfig(rig=RigConfig(duty_clamp=RIG_DUTY_CLAMP)).limits()
    text = out.read_text()
    for name, value in vars(limits).items():
        assert f".{name} = {value}" in text
    bad = tmp_path / "bad.h"
    refused = subprocess.run([sys.executable, "-m", "rig_sim.firmware_limits", "--set",
                              "thresholds.overspeed_rpm=100", "-o", str(bad)], cwd=ROOT, capture_output=True, text=True)
    assert refused.returncode == 2 and not bad.exists()
    assert len(refused.stderr.strip().splitlines()) == 1 and "overspeed" in refused.stderr
