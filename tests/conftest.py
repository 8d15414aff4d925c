"""pytest hooks: the fault table is of one run, the machine's stall witnesses watch the
realtime tests, and more than one unwitnessed external stall fails the suite."""

import json

import pytest

from helpers import (EXTERNAL_STALLS, FAULT_RESULTS, MAX_EXTERNAL_STALLS, ROOT, WITNESSED_STALLS, run_facts,
                     start_witnesses)

_witnesses = []
_realtime = []


@pytest.fixture(scope="session")
def root():
    return ROOT


def pytest_sessionstart(session):
    # The fault table is written from one test run's figures, never a mix of runs.
    FAULT_RESULTS.parent.mkdir(exist_ok=True)
    FAULT_RESULTS.write_text(json.dumps({"_run": run_facts()}, indent=2) + "\n")


def pytest_collection_finish(session):
    if any(item.get_closest_marker("realtime") for item in session.items):
        _realtime.append(True)
        _witnesses.extend(start_witnesses())


def pytest_terminal_summary(terminalreporter):
    if _realtime:
        terminalreporter.write_line(f"stall witnesses (SCHED_FIFO 99, one per CPU): {len(_witnesses)} ran"
                                    + ("" if _witnesses else ", SCHED_FIFO not permitted"))
    if WITNESSED_STALLS:
        terminalreporter.write_line("runs ended by a stall of the machine that its witnesses saw (counted):")
        for line in WITNESSED_STALLS:
            terminalreporter.write_line(f"  {line}")
    if EXTERNAL_STALLS:
        terminalreporter.write_line(f"runs ended by an external stall no witness saw (counted, at most "
                                    f"{MAX_EXTERNAL_STALLS}):")
        for line in EXTERNAL_STALLS:
            terminalreporter.write_line(f"  {line}")
        if len(EXTERNAL_STALLS) > MAX_EXTERNAL_STALLS:
            terminalreporter.write_line("more than that: the suite fails")


def pytest_sessionfinish(session, exitstatus):
    for proc in _witnesses:
        proc.terminate()
        proc.wait(5)
    if len(EXTERNAL_STALLS) > MAX_EXTERNAL_STALLS:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
