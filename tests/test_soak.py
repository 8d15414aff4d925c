"""`abs-hil soak`: back-to-back runs with every process's resources watched.

The soak runs in lockstep (one minute in make test, three in make soak): the same processes, bus, rings and files as a
realtime run, and resource growth is its point, not timing (the bench checks timing).
"""

import json
import os

import pytest

from abs_hil.series.soak import report

from helpers import hil_config, run_cli

# make test soaks for one minute; make soak for three (SOAK_MINUTES=3), with the same checks.
# What they guard fails at once either way: a file descriptor or a shared-memory segment left
# by a run shows from the second run on, and the loop's memory trend is per run.
# One worker runs this module's tests one after another: the sampler's test leaves a ring of a
# process that is gone on purpose, which a soak beside it would count as its own leak.
pytestmark = pytest.mark.xdist_group("soak")
SOAK_MINUTES = float(os.environ.get("SOAK_MINUTES", "1"))
RUN_S = 9.0  # one lockstep run with its start-up, measured 8-9 s on the 2-core VM


@pytest.mark.slow
def test_a_soak_stops_every_run_and_grows_no_memory_files_or_shared_memory(tmp_path):
    out = tmp_path / "soak"
    result = run_cli("abs-hil", "soak", "--minutes", f"{SOAK_MINUTES:g}", "--config", str(hil_config(tmp_path)),
                     "--clock", "lockstep", "--rerun", "off", "--out", str(out), timeout=SOAK_MINUTES * 60 + 240)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    r = json.loads((out / "soak.json").read_text())
    assert r["runs"] >= max(2, int(0.5 * SOAK_MINUTES * 60 / RUN_S)) and r["stopped"] == r["runs"]
    assert r["trace_rows_lost"] == 0 and r["frames_lost"] == 0
    loop = r["processes"]["loop"]
    assert loop["rss_trend_pct"] < 5.0, loop  # the raw end-to-end figure is in the report too
    assert loop["fds_at_end"] <= loop["fds_after_first_run"], loop
    for role in ("emulator", "logger"):  # a new one each run: nothing may carry over from run to run
        p = r["processes"][role]
        assert p["fds_last_run"] <= p["fds_first_run"], (role, p)
        assert p["rss_mb_last_run"] < 1.10 * p["rss_mb_first_run"], (role, p)
    assert r["shm_segments_max"] >= 2 and r["shm_segments_at_end"] == 0  # each run's two rings, then none
    assert r["samples"] >= SOAK_MINUTES * 60 * 2   # once a second, for the loop and at least one child
    assert f"soak of {SOAK_MINUTES:g} min: STOPPED" in result.stdout


def test_the_report_measures_growth_from_the_end_of_the_first_run():
    samples = [{"t_s": float(i), "run": run, "role": "loop", "pid": 1, "rss_mb": rss, "fds": 7, "shm_segments": 2}
               for i, (run, rss) in enumerate((("1", 40.0), ("1", 50.0), ("2", 50.0), ("3", 51.0), ("end", 52.0)))]
    r = report([{"result": "STOPPED", "telemetry": {"trace_rows_lost": 0, "frames_lost": 3}}], samples)
    assert r["processes"]["loop"]["rss_growth_pct"] == pytest.approx(4.0)
    assert r["processes"]["loop"]["rss_trend_pct"] == pytest.approx(2.0)  # run 2 at 50 MB, run 3 at 51
    assert r["frames_lost"] == 3 and r["stopped"] == 1


def test_soak_refuses_a_duration_of_zero_in_one_line():
    result = run_cli("abs-hil", "soak", "--minutes", "0")
    assert result.returncode == 2
    assert result.stderr.strip() == "abs-hil soak: --minutes 0: must be more than 0"


def test_the_sampler_counts_the_rings_of_a_live_run_and_one_left_behind_but_not_another_programs(tmp_path):
    """The soak's leak check watches the segments the rings really make (firmware_protocol.rings),
    and only those of its own processes: CI's soak failed at 2d55df2 counting two rings that a
    process killed earlier in the same `make test` had left in /dev/shm."""
    import csv
    import subprocess
    import sys
    import time
    from pathlib import Path

    from firmware_protocol.rings import SEGMENT_PREFIX, Ring, ring_creator
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    foreign = Path("/dev/shm", f"{SEGMENT_PREFIX}{int(gone.stdout)}_0badc0de")  # a ring of a process now gone
    foreign.write_bytes(b"\0" * 64)
    samples = tmp_path / "samples.csv"
    before = Ring(16, 4)  # a run's ring, then left behind by a run that did not clean up
    sampler = subprocess.Popen([sys.executable, "-m", "abs_hil.series.sampler", str(os.getpid()), str(samples)])
    try:
        time.sleep(2.5)
        live = Ring(16, 4)
        time.sleep(2.5)
        live.close()
        live.unlink()
        time.sleep(2.5)
    finally:
        sampler.terminate()
        sampler.wait(5)
        before.close()
        before.unlink()
        foreign.unlink()
    counts = [int(row["shm_segments"]) for row in csv.DictReader(samples.open()) if row["role"] == "loop"]
    base = counts[0]
    ours_at_start = sum(ring_creator(n) == os.getpid() for n in os.listdir("/dev/shm")) + 1  # + before, now gone
    assert base == ours_at_start  # the one left behind is seen; the other program's is not
    assert base + 1 in counts and counts[-1] == base  # the live one while it lived, and no longer after


def test_a_ring_names_the_process_that_made_it_and_no_other_name_does():
    from firmware_protocol.rings import Ring, ring_creator
    ring = Ring(4, 2)
    try:
        assert ring_creator(ring.shm.name) == os.getpid()
    finally:
        ring.close()
        ring.unlink()
    assert ring_creator("abs_hil_x_1") is None and ring_creator("other_abs_hil_12_ab") is None
    assert ring_creator("psm_12") is None
