"""pytest hooks: the fault table is of one run and of tests that passed, the machine's stall
witnesses watch the realtime tests, and more than one run excused as the machine's fails
the suite.

make test runs the suite in two parts, one after the other: `-m "not realtime"` on two
workers (pytest-xdist), then `-m realtime` alone. Each part (a worker's rows too) writes its
own file under test-output/fault_matrix.parts/; every session merges them into
test-output/fault_matrix.json, which is a whole run only when one session ran everything
or the two parts of make test both ran, on the same commit (tests/fault_table.py checks)."""

import json
import os
import shutil
import time

import pytest
from transport_floor import describe as describe_floor
from transport_floor import measure as measure_floor

from helpers import (
    EXCUSED_RUNS,
    FAULT_PARTS,
    FAULT_RESULTS,
    IDENTIFICATIONS,
    MAX_EXCUSED_RUNS,
    ROOT,
    free_port,
    merge_fault_parts,
    part_file,
    run_facts,
    settle_rows,
    start_witnesses,
)

_witnesses = []
_realtime = []
# The machine's transport floor (tests/transport_floor.py) before each realtime test that keeps
# time on this host: a figure under it serves the tests of the next FLOOR_MAX_AGE_S; one over
# it is measured again, up to FLOOR_TRIES times (once, after a skip), before the test is
# skipped. This VM's speed swings within minutes (a bare exchange's p99 481 us, then 1305 us ten minutes later, AMD
# EPYC, 2026-12-22): one figure at the start would not say how the machine was a quarter of
# an hour later, and one slow figure would skip every test after it (they take no time).
_floors: list[dict] = []
_floor_skips: list[str] = []
FLOOR_SECONDS = 3.0
FLOOR_MAX_AGE_S = 60.0
FLOOR_TRIES = 3
FLOOR_FILE = ROOT / "test-output" / "transport-floor.json"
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
        FLOOR_FILE.unlink(missing_ok=True)
        _witnesses.extend(start_witnesses())


def _needs_host_timing(item) -> bool:
    """A realtime test whose runs keep time on this host (the SocketCAN guest's run in its own
    kernel, in lockstep: correctness, not timing)."""
    return item.get_closest_marker("realtime") is not None and item.get_closest_marker("socketcan") is None


def _measure_floor() -> dict:
    _floors.append(measure_floor(FLOOR_SECONDS, free_port()))
    FLOOR_FILE.parent.mkdir(parents=True, exist_ok=True)
    FLOOR_FILE.write_text(json.dumps(_floors, indent=2) + "\n")
    return _floors[-1]


def _floor_now() -> list[dict]:
    """The figures this test is judged on: a recent one under the floor, or up to FLOOR_TRIES
    new ones, the last under it or all over it."""
    last = _floors[-1] if _floors else None
    if last is not None and not last["below_floor"] and time.time() - last["at_unix_s"] <= FLOOR_MAX_AGE_S:
        return [last]
    # Right after a skip for the floor, one figure decides: a slow spell then costs one
    # measurement a test, and the first figure under the limit lets the tests run again.
    tries = 1 if last is not None and last["below_floor"] else FLOOR_TRIES
    tried = [_measure_floor()]
    while tried[-1]["below_floor"] and len(tried) < tries:
        tried.append(_measure_floor())
    return tried


def pytest_runtest_setup(item):
    # A machine whose bare exchange cannot keep the contract now lacks what a realtime test
    # needs; the floor has no product code in it (tests/transport_floor.py).
    if not _needs_host_timing(item) or not _controller(item.config):
        return
    figures = _floor_now()
    if figures[-1]["below_floor"]:
        _floor_skips.append(item.nodeid)
        best = min(figures, key=lambda f: f["rtt_p99_us"])
        pytest.skip(f"{len(figures)} measurement(s) in a row over the limit, the best: {describe_floor(best)} "
                    f"(test-output/{FLOOR_FILE.name})")


def pytest_terminal_summary(terminalreporter):
    if _floors:
        over = [f for f in _floors if f["below_floor"]]
        worst = max(_floors, key=lambda f: f["rtt_p99_us"])
        terminalreporter.write_line(
            f"transport floor (tests/transport_floor.py, before the realtime tests): {len(_floors)} measured, "
            f"{len(over)} over the {worst['p99_max_us']:.0f} us limit at p99; {len(_floor_skips)} tests skipped "
            f"for it; the worst: {describe_floor(worst)}")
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
    if not _controller(session.config):
        return
    if len(EXCUSED_RUNS) > MAX_EXCUSED_RUNS:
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
                           "excused_runs": EXCUSED_RUNS, "skipped_for_the_floor": _floor_skips}}
    part_file(part).write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    FAULT_RESULTS.write_text(json.dumps(merge_fault_parts(MAKE_TEST_PARTS), indent=2, sort_keys=True) + "\n")
