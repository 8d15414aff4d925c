"""pytest hooks: the fault table is of one run, and more than one external stall fails the suite."""

import json

import pytest

from helpers import EXTERNAL_STALLS, FAULT_RESULTS, MAX_EXTERNAL_STALLS, ROOT, run_facts


@pytest.fixture(scope="session")
def root():
    return ROOT


def pytest_sessionstart(session):
    # The fault table is written from one test run's figures, never a mix of runs.
    FAULT_RESULTS.parent.mkdir(exist_ok=True)
    FAULT_RESULTS.write_text(json.dumps({"_run": run_facts()}, indent=2) + "\n")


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
