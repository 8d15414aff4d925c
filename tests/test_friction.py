import math

import pytest

from rig_sim.friction import ROADS, peak, reference_table
from sil_harness.config import load


def test_rig_curve_peaks_at_0_3954_near_slip_0_187():
    slip, mu = peak(ROADS["rig"])
    assert mu == pytest.approx(0.3954, abs=5e-4)
    assert slip == pytest.approx(0.187, abs=0.002)


@pytest.mark.parametrize("road, slip_target", [("rough_ice", 0.1), ("compact_snow", 0.2), ("dry_asphalt", 0.3)])
def test_simulated_roads_sit_in_the_rigs_range_with_the_papers_reference_slips(road, slip_target):
    slip, mu = peak(ROADS[road], 0.0)
    assert slip == pytest.approx(slip_target, abs=0.005)
    assert mu <= 0.45
    # The brake lever needs sin(phi) - mu cos(phi) > 0 everywhere on the curve.
    assert max(ROADS[road].mu(s / 100) for s in range(101)) < math.tan(math.radians(65.61))


def test_peak_slip_falls_with_speed_on_simulated_roads():
    slips = [s for _, s in reference_table(ROADS["dry_asphalt"], (0.0, 10.0, 20.0))]
    assert slips[0] > slips[1] > slips[2]


@pytest.mark.parametrize("config", ["configs/paper_sim.yaml", "configs/rig_sim.yaml"])
def test_config_reference_tables_are_the_peaks_of_the_road_curves(root, config):
    cfg = load(str(root / config))
    for road, points in cfg.reference_slip.items():
        for speed, slip in points:
            assert slip == pytest.approx(peak(ROADS[road], speed)[0], abs=1e-4), (road, speed)
