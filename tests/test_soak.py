"""`abs-hil soak`: back-to-back runs with every process's resources watched.

The 3-minute version runs in lockstep: the same processes, bus, rings and files as a
realtime run, and resource growth is its point, not timing (the bench checks timing).
"""

import json

import pytest

from abs_hil.soak import report
from helpers import run_cli


@pytest.mark.slow
def test_a_three_minute_soak_stops_every_run_and_grows_no_memory_files_or_shared_memory(tmp_path):
    out = tmp_path / "soak"
    result = run_cli("abs-hil", "soak", "--minutes", "3", "--clock", "lockstep", "--rerun", "off", "--out", str(out),
                     timeout=420)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    r = json.loads((out / "soak.json").read_text())
    assert r["runs"] >= 20 and r["stopped"] == r["runs"]
    assert r["trace_rows_lost"] == 0 and r["frames_lost"] == 0
    loop = r["processes"]["loop"]
    assert loop["rss_trend_pct"] < 5.0, loop  # the raw end-to-end figure is in the report too
    assert loop["fds_at_end"] <= loop["fds_after_first_run"], loop
    for role in ("emulator", "logger"):  # a new one each run: nothing may carry over from run to run
        p = r["processes"][role]
        assert p["fds_last_run"] <= p["fds_first_run"], (role, p)
        assert p["rss_mb_last_run"] < 1.10 * p["rss_mb_first_run"], (role, p)
    assert r["shm_segments_max"] >= 2 and r["shm_segments_at_end"] == 0  # each run's two rings, then none
    assert r["samples"] >= 3 * 60 * 2   # once a second, for the loop and at least one child
    assert "soak of 3 min: STOPPED" in result.stdout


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


def test_the_sampler_counts_the_rings_of_a_live_run_and_one_left_behind(tmp_path):
    """The soak's leak check watches the segments the rings really make (firmware_protocol.rings)."""
    import csv
    import os
    import subprocess
    import sys
    import time

    from firmware_protocol.rings import Ring
    samples = tmp_path / "samples.csv"
    before = Ring(16, 4)  # a run's ring, then left behind by a run that did not clean up
    sampler = subprocess.Popen([sys.executable, "-m", "abs_hil.sampler", str(os.getpid()), str(samples)])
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
    counts = [int(row["shm_segments"]) for row in csv.DictReader(samples.open()) if row["role"] == "loop"]
    base = counts[0]
    assert base >= 1  # the one left behind is seen
    assert base + 1 in counts and counts[-1] == base  # the live one while it lived, and no longer after
