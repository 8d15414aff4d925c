"""`abs-hil bench` as a command, and the pieces its figures come from."""

import json
import subprocess
import sys

import numpy as np
import pytest

from abs_hil.analysis.cpu import cpu_shares
from abs_hil.series.bench import format_report, parse_histogram

from helpers import ROOT, run_cli


def test_cpu_shares_are_cpu_seconds_per_wall_second_per_phase_and_before_stopped():
    t = np.arange(0.0, 4.001, 0.1)
    phase = np.where(t <= 2.0, "SPIN_UP", np.where(t <= 3.5, "ABS", "STOPPED"))
    rate = np.where(t <= 2.0, 0.1, 0.3)  # CPU per wall second: 10 %, then 30 %
    cpu = np.concatenate([[0.0], np.cumsum(np.diff(t) * rate[1:])])
    shares = cpu_shares(t, phase, cpu)
    assert shares["SPIN_UP"] == 0.1 and shares["ABS"] == 0.3 and shares["STOPPED"] == 0.3
    assert shares["last_1s_before_STOPPED"] == 0.3
    assert shares["run"] == round((cpu[-1]) / 4.0, 4)


def test_cyclictest_histogram_counts_wake_ups_over_one_period_late():
    text = "# Histogram\n000050 000900\n000100 000090\n001001 000008\n# Total: 000001000\n" \
           "# Max Latencies: 04000\n# Histogram Overflows: 00002\n"
    floor = parse_histogram(text)
    assert floor["n"] == 1000 and floor["late_over_1ms"] == 10
    assert floor["p50"] == 50 and floor["p99"] == 100 and floor["p99.9"] == float("inf")
    assert floor["max"] == 4000


@pytest.mark.parametrize("floor_late, said", [(3, "ratio 3.33"), (0, "no ratio: the floor saw none")])
def test_the_report_gives_missed_cycles_over_the_floor_only_where_the_floor_saw_some(floor_late, said):
    latency = {"p50": 20.0, "p99": 40.0, "p99.9": 90.0, "max": 300.0}
    report = {"machine": "vm", "date": "2026-12-17", "commit": "abc1234", "policy": "SCHED_FIFO 50", "cpu_hog": False,
              "stopped": 1, "runs": 1, "external_stalls": 0, "results": ["STOPPED"], "host_steal_ms": [0.0],
              "missed_cycles": 10, "cycles": 10_000, "missed_per_1000": 1.0, "wake_lateness_us": latency,
              "floor": {**latency, "n": 10_000, "late_over_1ms": floor_late},
              "floor_late_per_1000": round(1000 * floor_late / 10_000, 2), "cpu_share_worst_run": {},
              "control_worst_run": {"segments": {}, "stop_distance_ratio": None},
              "emulator_reply_latency_p99_us_worst_run": {}}
    text = format_report(report)
    assert f"over 1 ms late = {report['floor_late_per_1000']:.2f} per 1000; {said}" in text and "inf" not in text


def test_the_loops_lateness_counts_each_skipped_deadline_as_cyclictest_would():
    from abs_hil.series.bench import lateness_as_cyclictest_counts_it
    k = np.array([0, 1, 2, 6, 7])               # the wake-up of cycle 6 skipped deadlines 3, 4 and 5
    lateness = np.array([10.0, 20.0, 30.0, 40.0, 15.0])
    counted = lateness_as_cyclictest_counts_it(lateness, k, 0.001)
    # cyclictest, held up as long, wakes for deadline 3 at 3.04 ms late, then at once for 4 and 5.
    assert sorted(counted) == [10.0, 15.0, 20.0, 30.0, 40.0, 1040.0, 2040.0, 3040.0]
    assert (lateness_as_cyclictest_counts_it(lateness, np.arange(5), 0.001) == lateness).all()


@pytest.mark.realtime
@pytest.mark.slow
def test_bench_runs_the_default_experiment_and_reports_against_the_floor(tmp_path):
    out = tmp_path / "bench"
    result = run_cli("abs-hil", "bench", "--runs", "1", "--floor-cycles", "2000", "--rerun", "off",
                     "--out", str(out), timeout=180)
    report = json.loads((out / "bench.json").read_text())
    assert report["runs"] == 1 and (out / "run-01" / "summary.json").exists()
    assert report["stopped"] == 1 and result.returncode == 0, result.stdout + result.stderr
    assert f"STOPPED: {report['stopped']} of 1 runs" in result.stdout
    assert {"loop", "emulator", "logger"} == set(report["cpu_share_worst_run"])
    assert len(report["host_steal_ms"]) == 1 and report["host_steal_ms"][0] >= 0
    assert "host steal per run" in result.stdout
    # every deadline is a wake-up sample, a skipped one counted as cyclictest counts its own
    assert report["wake_lateness_us"]["n"] == report["cycles"]
    floor = report["floor"]
    assert ("n" in floor and floor["n"] == 2000) or "cyclictest" in floor["error"]


def test_bench_rejects_a_bad_run_count_in_one_line():
    result = run_cli("abs-hil", "bench", "--runs", "0")
    assert result.returncode == 2 and "--runs: 0 must be at least 1" in result.stderr
    result = run_cli("abs-hil", "bench", "--floor-cycles", "-5")
    assert result.returncode == 2 and "--floor-cycles: -5 must be at least 0" in result.stderr


@pytest.mark.slow
def test_sil_bench_prints_speed_and_campaign_scaling_figures(tmp_path):
    out = tmp_path / "bench.json"
    result = subprocess.run([sys.executable, "-m", "sil_harness.speed_bench", "--repeat", "1", "--runs", "6",
                             "--json", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "speed-up 2 workers over 1" in result.stdout
    figures = json.loads(out.read_text())
    assert [r["scenario"] for r in figures["speed"]] == ["paper scenario, SIL paper fidelity",
                                                         "paper scenario, SIL rig fidelity",
                                                         "lockstep experiment in-process"]
    assert all(r["loop_x_real_time"] > 1.0 for r in figures["speed"])
    for workers in ("1", "2"):
        assert len(figures["campaign"][workers]["rss_mb_first_last"]) == int(workers)


def test_sil_bench_rejects_a_run_count_below_two_in_one_line():
    result = subprocess.run([sys.executable, "-m", "sil_harness.speed_bench", "--runs", "1"], cwd=ROOT,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "--runs at least 2" in result.stderr.strip().splitlines()[-1]
