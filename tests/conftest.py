"""pytest hooks: the fault table is of one run and of tests that passed, the machine's stall
witnesses watch the realtime tests, and more than one run excused as the machine's fails
the suite."""

import json

import pytest

from helpers import EXCUSED_RUNS, FAULT_RESULTS, MAX_EXCUSED_RUNS, ROOT, run_facts, settle_rows, start_witnesses

_witnesses = []
_realtime = []


@pytest.fixture(scope="session")
def root():
    return ROOT


def pytest_sessionstart(session):
    # The fault table is written from one test run's figures, never a mix of runs.
    FAULT_RESULTS.parent.mkdir(exist_ok=True)
    FAULT_RESULTS.write_text(json.dumps({"_run": run_facts()}, indent=2) + "\n")


_failed: list[str] = []


def pytest_runtest_logreport(report):
    """A test's fault-table rows reach the table only once its call has passed."""
    settle_rows(report)
    if report.failed:
        _failed.append(report.nodeid)


def pytest_collection_finish(session):
    if any(item.get_closest_marker("realtime") for item in session.items):
        _realtime.append(True)
        _witnesses.extend(start_witnesses())


def pytest_terminal_summary(terminalreporter):
    if _realtime:
        terminalreporter.write_line(f"stall witnesses (SCHED_FIFO 99, one per CPU): {len(_witnesses)} ran"
                                    + ("" if _witnesses else ", SCHED_FIFO not permitted"))
    if EXCUSED_RUNS:
        terminalreporter.write_line(f"runs excused as ended by the machine, each run again once (at most "
                                    f"{MAX_EXCUSED_RUNS}), with their evidence:")
        for line in EXCUSED_RUNS:
            terminalreporter.write_line(f"  {line}")
        if len(EXCUSED_RUNS) > MAX_EXCUSED_RUNS:
            terminalreporter.write_line("more than that: the suite fails")


def pytest_sessionfinish(session, exitstatus):
    for proc in _witnesses:
        proc.terminate()
        proc.wait(5)
    if len(EXCUSED_RUNS) > MAX_EXCUSED_RUNS:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
    # Whether this session may give the fault table its figures (tests/fault_table.py checks).
    option = session.config.option
    whole = not option.keyword and not option.markexpr and not option.deselect and \
        session.config.args == list(session.config.getini("testpaths"))
    data = json.loads(FAULT_RESULTS.read_text()) if FAULT_RESULTS.exists() else {"_run": run_facts()}
    data["_session"] = {"exit_status": int(session.exitstatus), "failed": sorted(set(_failed)),
                        "collected": session.testscollected, "whole_suite": whole,
                        "excused_runs": EXCUSED_RUNS}
    FAULT_RESULTS.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
