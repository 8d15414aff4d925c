import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from abs_hil.supervisor import LINK_FAULTS
from firmware_protocol.process import start_ready

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def run_cli(name: str, *args: str, cwd: Path = ROOT, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run one of the project's console scripts as a user would."""
    return subprocess.run([str(BIN / name), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


_next_port = [44000 + (os.getpid() % 400) * 20]


def free_port() -> int:
    """A port of this test's own on the host-local bus (hop_limit 0): buses differ by port."""
    _next_port[0] += 1
    return _next_port[0]


def hil_config(tmp_path: Path, port: int | None = None, **changes: str) -> Path:
    """configs/hil.yaml on a port of the test's own (hop_limit 0), with text replacements."""
    text = (ROOT / "configs/hil.yaml").read_text().replace("port: 43113", f"port: {port or free_port()}")
    for old, new in changes.items():
        assert old in text, old
        text = text.replace(old, new)
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "hil.yaml"
    path.write_text(text)
    return path


class RigSimProcess:
    """A real rig-sim process on its own port, started and stopped by a test."""

    def __init__(self, *args: str, port: int | None = None, out: Path | None = None):
        self.port = port or free_port()
        self.out = out
        cmd = [str(BIN / "rig-sim"), "--port", str(self.port), *args]
        if out is not None:
            cmd += ["--out", str(out)]
        self.proc = start_ready(cmd, cwd=ROOT)

    def stop(self, sig=signal.SIGTERM, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


FAULT_RESULTS = ROOT / "test-output" / "fault_matrix.json"
FAULT_GROUPS = ("loss", "delay", "stall", "duplicate", "corrupt", "kill", "signal", "bus", "traffic", "input",
                "rig", "config")


def pytest_sessionstart(session):
    # The README's fault table is printed from one test run's figures, never a mix of runs.
    FAULT_RESULTS.unlink(missing_ok=True)


def record_fault(group: str, case: str, expected: str, measured: str, **figures) -> None:
    """One row of the README's fault table (tests/fault_table.py prints it), from this run."""
    assert group in FAULT_GROUPS, group
    FAULT_RESULTS.parent.mkdir(exist_ok=True)
    data = json.loads(FAULT_RESULTS.read_text()) if FAULT_RESULTS.exists() else {}
    data[f"{group}: {case}"] = {"group": group, "case": case, "expected": expected, "measured": measured,
                                "figures": figures}
    FAULT_RESULTS.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


# A run ended by the machine, not the product: a link fault after the loop itself woke more
# than 20 ms late (summary.json 'external_stall'). Each is counted; more than one such run
# in a suite fails the suite (pytest_sessionfinish), so an overloaded product cannot hide.
EXTERNAL_STALLS: list[str] = []
MAX_EXTERNAL_STALLS = 1


def ended_by_external_stall(summary: dict) -> bool:
    fault = summary.get("fault") or {}
    return bool(summary.get("external_stall")) and fault.get("kind") in {k.value for k in LINK_FAULTS}


def counted_external_stall(what: str, summary: dict) -> bool:
    """True, and counted, when `summary` is of a run that a proven external stall ended."""
    if not ended_by_external_stall(summary):
        return False
    EXTERNAL_STALLS.append(f"{what}: {summary['result'][:90]} (the loop woke {summary['max_wake_lateness_ms']} ms late)")
    return True


def realtime_run(what: str, start):
    """start() -> (completed process, summary dict, ...). Run again once, and count it, only
    when the first run was ended by a proven external stall; any other outcome is the test's."""
    outcome = start()
    if counted_external_stall(what, outcome[1]):
        outcome = start()
    return outcome


def pytest_terminal_summary(terminalreporter):
    if EXTERNAL_STALLS:
        terminalreporter.write_line(f"runs ended by an external stall (counted, at most {MAX_EXTERNAL_STALLS}):")
        for line in EXTERNAL_STALLS:
            terminalreporter.write_line(f"  {line}")
        if len(EXTERNAL_STALLS) > MAX_EXTERNAL_STALLS:
            terminalreporter.write_line("more than that: the suite fails")


def pytest_sessionfinish(session, exitstatus):
    if len(EXTERNAL_STALLS) > MAX_EXTERNAL_STALLS:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
