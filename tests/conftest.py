"""pytest hooks: the fault table is of one run and of tests that passed, the machine's stall
witnesses and the transport floor (tests/floor_gate.py) watch the realtime tests, and more
runs excused as the machine's than helpers allows fail the suite.

make test runs the suite in two parts, one after the other: `-m "not realtime"` on two
workers (pytest-xdist), then `-m realtime` alone. Each part (a worker's rows too) writes its
own file under test-output/fault_matrix.parts/; every session merges them into
test-output/fault_matrix.json, which is a whole run only when one session ran everything
or the two parts of make test both ran, on the same commit (tests/fault_table.py checks)."""

import json
import os
import shutil

import floor_gate
import pytest
from transport_floor import describe as describe_floor

from helpers import (
    EXCUSED_RUNS,
    FAULT_PARTS,
    FAULT_RESULTS,
    FLOOR_EXCUSED_RUNS,
    IDENTIFICATIONS,
    MAX_EXCUSED_RUNS,
    MAX_FLOOR_EXCUSED_RUNS,
    ROOT,
    merge_fault_parts,
    part_file,
    run_facts,
    settle_rows,
    start_witnesses,
)

_witnesses = []
_realtime = []
# The two parts of make test: after the first, the second completes the run.
MAKE_TEST_PARTS = ("not realtime", "realtime")


@pytest.fixture(scope="session")
def root():
    return ROOT


def _part(config) -> str:
    return config.option.markexpr or "all"


def _worker() -> str:
    return os.environ.get("PYTEST_XDIST_WORKER", "main")


def _controller(config) -> bool:
    return not hasattr(config, "workerinput")  # an xdist worker has it


def pytest_sessionstart(session):
    # The fault table is written from one test run's figures, never a mix of runs: a part
    # starts its own files afresh, and a whole run or the first part of make test every file.
    if not _controller(session.config):
        return
    FAULT_PARTS.mkdir(parents=True, exist_ok=True)
    part = _part(session.config)
    first = part in ("all", MAKE_TEST_PARTS[0])
    for f in FAULT_PARTS.glob("*.json"):
        if first or f.name.startswith(part_file(part).stem + "."):
            f.unlink()
    if first:  # identifications made by an earlier run's code are not this run's
        shutil.rmtree(IDENTIFICATIONS, ignore_errors=True)


_failed: list[str] = []


def pytest_runtest_logreport(report):
    """A test's fault-table rows reach the table only once its call has passed. The rows are
    kept in the process that ran the test (an xdist worker's own file)."""
    settle_rows(report, part_file(_part_of_running(), _worker()))
    if report.failed:
        _failed.append(report.nodeid)


_CONFIG = []


def pytest_configure(config):
    _CONFIG.append(config)


def _part_of_running() -> str:
    return _part(_CONFIG[0]) if _CONFIG else "all"


def pytest_collection_finish(session):
    if any(item.get_closest_marker("realtime") for item in session.items):
        _realtime.append(True)
        floor_gate.FLOOR_FILE.unlink(missing_ok=True)
        _witnesses.extend(start_witnesses())


def _needs_host_timing(item) -> bool:
    """A realtime test whose runs keep time on this host (the SocketCAN guest's run in its own
    kernel, in lockstep: correctness, not timing)."""
    return item.get_closest_marker("realtime") is not None and item.get_closest_marker("socketcan") is None


def pytest_runtest_setup(item):
    # A machine whose bare exchange cannot keep the contract now lacks what a realtime test
    # needs; the floor has no product code in it (tests/transport_floor.py).
    if not _needs_host_timing(item) or not _controller(item.config):
        return
    figures = floor_gate.floor_now()
    if figures[-1]["below_floor"]:
        floor_gate.SKIPS.append(item.nodeid)
        best = min(figures, key=lambda f: f["rtt_p99_us"])
        pytest.skip(f"{len(figures)} measurement(s) in a row over the limit, the best: {describe_floor(best)} "
                    f"(test-output/{floor_gate.FLOOR_FILE.name})")


def pytest_terminal_summary(terminalreporter):
    if floor_gate.FLOORS:
        over = [f for f in floor_gate.FLOORS if f["below_floor"]]
        worst = max(floor_gate.FLOORS, key=lambda f: f["rtt_p99_us"])
        terminalreporter.write_line(
            f"transport floor (tests/transport_floor.py, before the realtime tests): {len(floor_gate.FLOORS)} "
            f"measured, {len(over)} over the {worst['p99_max_us']:.0f} us limit at p99; {len(floor_gate.SKIPS)} "
            f"tests skipped for it; the worst: {describe_floor(worst)}")
    if _realtime:
        terminalreporter.write_line(f"stall witnesses (SCHED_FIFO 99, one per CPU): {len(_witnesses)} ran"
                                    + ("" if _witnesses else ", SCHED_FIFO not permitted"))
    if EXCUSED_RUNS or FLOOR_EXCUSED_RUNS:
        terminalreporter.write_line(f"runs excused as ended by the machine, each run again once (at most "
                                    f"{MAX_EXCUSED_RUNS} by a stall and {MAX_FLOOR_EXCUSED_RUNS} by the floor after "
                                    f"them), with their evidence:")
        for line in EXCUSED_RUNS + FLOOR_EXCUSED_RUNS:
            terminalreporter.write_line(f"  {line}")
        if _too_many_excused():
            terminalreporter.write_line("more than that: the suite fails")


def _too_many_excused() -> bool:
    return len(EXCUSED_RUNS) > MAX_EXCUSED_RUNS or len(FLOOR_EXCUSED_RUNS) > MAX_FLOOR_EXCUSED_RUNS


def pytest_sessionfinish(session, exitstatus):
    for proc in _witnesses:
        proc.terminate()
        proc.wait(5)
    if not _controller(session.config):
        return
    if _too_many_excused():
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
    # Whether this session may give the fault table its figures (tests/fault_table.py checks).
    option = session.config.option
    unselected = not option.keyword and not option.deselect and \
        session.config.args == list(session.config.getini("testpaths"))
    part = _part(session.config)
    rows = {}
    for f in sorted(FAULT_PARTS.glob(part_file(part, "*").name)):  # this part's rows, each worker's
        rows.update(json.loads(f.read_text()))
        f.unlink()
    record = {**rows, "_run": run_facts(),
              "_session": {"part": part, "exit_status": int(session.exitstatus), "failed": sorted(set(_failed)),
                           "collected": session.testscollected, "unselected": unselected,
                           "excused_runs": EXCUSED_RUNS + FLOOR_EXCUSED_RUNS,
                           "skipped_for_the_floor": floor_gate.SKIPS}}
    part_file(part).write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    FAULT_RESULTS.write_text(json.dumps(merge_fault_parts(MAKE_TEST_PARTS), indent=2, sort_keys=True) + "\n")
