"""A run that cannot start leaves nothing behind: no child process, no shared memory, no
half-written run folder, and one line saying why."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_protocol.rings import ring_creator

from helpers import hil_config, run_cli


def _shared_memory() -> set[str]:
    """/dev/shm but the rings of a run still under way (another xdist worker's): a ring names
    the process that made it (ring_creator), so one whose maker is gone is left behind."""
    if not Path("/dev/shm").is_dir():
        return set()
    return {p.name for p in Path("/dev/shm").iterdir()
            if (pid := ring_creator(p.name)) is None or not Path(f"/proc/{pid}").exists()}


def _processes_writing_to(folder: Path) -> list[str]:
    found = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit() and int(proc.name) != os.getpid():
            try:
                cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if str(folder) in cmdline:
                found.append(cmdline)
    return found


def _run_that_fails_to_start(tmp_path: Path, config: Path, out: Path):
    before = _shared_memory()
    result = run_cli("abs-hil", "run", "--config", str(config), "--out", str(out), "--quiet")
    assert result.returncode == 4, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert _shared_memory() <= before, "shared-memory rings left behind"
    assert not _processes_writing_to(out), "a logger or emulator is still running"
    return lines[0]


def test_a_logger_that_cannot_start_leaves_no_bus_child_rings_or_files(tmp_path):
    out = tmp_path / "run"
    (out / "trace.csv.part").mkdir(parents=True)  # the logger cannot open its trace file
    line = _run_that_fails_to_start(tmp_path, hil_config(tmp_path), out)
    assert "telemetry logger did not start" in line and str(out) in line
    assert sorted(p.name for p in out.iterdir()) == ["trace.csv.part"]  # only what the test made


def test_a_realtime_setup_that_fails_after_the_emulator_started_stops_it_and_cleans_up(tmp_path):
    config = hil_config(tmp_path, realtime__cpu=1000, realtime__require=True)
    out = tmp_path / "run"
    line = _run_that_fails_to_start(tmp_path, config, out)
    assert "CPU affinity" in line
    assert not out.exists()


LOGGER_WITH_AN_INTERPRETER_IT_CANNOT_RUN = """
import sys
if sys.argv[3] == "tracker running":
    from multiprocessing import resource_tracker
    resource_tracker.ensure_running()
sys.executable = sys.argv[1]  # as a venv whose python this user may not run (multiprocessing reads it at import)
from pathlib import Path
from abs_hil.runtime.telemetry import Telemetry, TelemetryUnavailable
try:
    Telemetry(Path(sys.argv[2]), False, "can0")
except TelemetryUnavailable as exc:
    print(exc)
    sys.exit(4)
"""


@pytest.mark.parametrize("tracker", ["tracker not started", "tracker running"])
def test_telemetry_without_a_runnable_interpreter_is_one_error_with_no_rings_left(tmp_path, tracker):
    python = tmp_path / "python"
    python.write_text("")  # not executable, not even by root
    before = _shared_memory()
    result = subprocess.run([sys.executable, "-c", LOGGER_WITH_AN_INTERPRETER_IT_CANNOT_RUN, str(python),
                             str(tmp_path), tracker], capture_output=True, text=True, timeout=60)
    assert result.returncode == 4, result.stderr
    # Without a tracker, which step fails first is a race: either way the line names the interpreter.
    assert f"run {python}" in result.stdout and "Traceback" not in result.stderr, result.stdout + result.stderr
    assert _shared_memory() <= before, "shared-memory rings left behind"
