"""`make bench-identify` in the suite: one plant nobody tuned for, from a fixed seed, identified
in lockstep and fitted from maker with the commands as a user types them, and scored against
its truth. The bench's own runs draw a new seed each time (docs/results.md has them); this
one is fixed so that the suite does not fail by design one run in twenty."""

import json
import subprocess
import sys

import pytest

from sil_harness.fit_score import BRAKE_START

from helpers import ROOT, free_port

# Plant PLANT of seed SEED's draw of PLANTS (the bench's seed of 2026-12-22, docs/results.md),
# chosen for its margins there: every parameter within 0.3 of its tolerance (the viscous
# split's the most), so that a machine's last bits do not decide it.
SEED, PLANTS, PLANT = 537445712, 20, 16
# Measured on that plant (AMD EPYC VM, 2026-12-22): RMS 1.019 times the counts' noise floor.
ABOVE_FLOOR_AT_MOST = 1.2


def _bench(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sil_harness.identify_bench", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("args, wrong", [(["--plants", "0"], "--plants 0"),
                                         (["--plants", "3", "--plant", "3"], "--plant 3"),
                                         (["--realtime", "-1"], "--realtime -1")])
def test_a_bench_asked_for_plants_it_cannot_draw_is_refused_in_one_line(args, wrong):
    done = _bench(*args)
    assert done.returncode == 2 and wrong in done.stderr.splitlines()[-1], done.stderr
    assert "identify-bench:" not in done.stdout  # refused before anything ran


@pytest.mark.slow
def test_a_plant_nobody_tuned_for_is_recovered_within_the_benchs_tolerances(tmp_path):
    report = tmp_path / "bench.json"
    done = _bench("--seed", str(SEED), "--plants", str(PLANTS), "--plant", str(PLANT), "--realtime", "0",
                  "--port", str(free_port()), "--json", str(report), timeout=1200)
    print(done.stdout)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    (result,) = json.loads(report.read_text())["results"]
    assert result["clock"] == "lockstep" and result["fit"]["written"]
    assert result["fit"]["above_floor"] <= ABOVE_FLOOR_AT_MOST
    score = result["score"]
    misses = {name: s["error"] for name, s in score.items() if not s["within"]}
    assert not misses
    uncovered = [name for name, s in score.items() if s["covered"] is False]
    assert not uncovered
    assert set(score) >= {BRAKE_START, "brake_jump_nm", "a", "wheel_viscous_nms"}
