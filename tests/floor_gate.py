"""The machine's transport floor (tests/transport_floor.py) as the realtime tests' gate: one
record of every measurement in a session, shared by conftest (before each realtime test that
keeps time on this host) and helpers.realtime_run (right after a run that a slow machine can
have ended).

A figure under the limit serves the tests of the next FLOOR_MAX_AGE_S; one over it is
measured again, up to FLOOR_TRIES times (once, after a skip), before the test is skipped.
This VM's speed swings within minutes (a bare exchange's p99 481 us, then 1305 us ten
minutes later, AMD EPYC, 2026-12-22): one figure at the start would not say how the machine
was a quarter of an hour later, and one slow figure would skip every test after it (they
take no time)."""

from __future__ import annotations

import json
import time

from transport_floor import measure

from helpers import ROOT, free_port

FLOORS: list[dict] = []
SKIPS: list[str] = []      # the tests skipped for the floor, by node id
FLOOR_SECONDS = 3.0
FLOOR_MAX_AGE_S = 60.0
FLOOR_TRIES = 3
FLOOR_FILE = ROOT / "test-output" / "transport-floor.json"


def measure_now() -> dict:
    """One measurement, kept in FLOORS and test-output/transport-floor.json."""
    FLOORS.append(measure(FLOOR_SECONDS, free_port()))
    FLOOR_FILE.parent.mkdir(parents=True, exist_ok=True)
    FLOOR_FILE.write_text(json.dumps(FLOORS, indent=2) + "\n")
    return FLOORS[-1]


def floor_now(fresh: bool = False) -> list[dict]:
    """The figures a test is judged on: a recent one under the limit (unless `fresh`), or up
    to FLOOR_TRIES new ones, the last under it or all over it."""
    last = FLOORS[-1] if FLOORS else None
    if (not fresh and last is not None and not last["below_floor"]
            and time.time() - last["at_unix_s"] <= FLOOR_MAX_AGE_S):
        return [last]
    # Right after a skip for the floor, one figure decides: a slow spell then costs one
    # measurement a test, and the first figure under the limit lets the tests run again.
    tries = 1 if not fresh and last is not None and last["below_floor"] else FLOOR_TRIES
    tried = [measure_now()]
    while tried[-1]["below_floor"] and len(tried) < tries:
        tried.append(measure_now())
    return tried
