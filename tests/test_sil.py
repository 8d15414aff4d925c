"""What the SIL must show (issue: paper fidelity and rig fidelity results)."""

import json

import pytest

from helpers import run_cli


@pytest.fixture(scope="module")
def paper_runs(tmp_path_factory):
    out = {}
    for mode in ("nffc+pd", "pd"):
        folder = tmp_path_factory.mktemp(mode.replace("+", "_"))
        result = run_cli("abs-hil", "simulate", "--config", "configs/paper_sim.yaml",
                         "--controller", mode, "--out", str(folder))
        assert result.returncode == 0, result.stderr
        out[mode] = (folder, json.loads((folder / "summary.json").read_text()))
    return out


@pytest.fixture(scope="module")
def rig_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("rig")
    result = run_cli("abs-hil", "simulate", "--config", "configs/rig_sim.yaml", "--out", str(folder),
                     "--no-figures")
    assert result.returncode == 0, result.stderr
    return folder, json.loads((folder / "summary.json").read_text())


def test_paper_fidelity_nffc_tracks_every_road_and_takes_over_from_pd(paper_runs):
    summary = paper_runs["nffc+pd"][1]
    assert [s["road"] for s in summary["segments"]] == ["rough_ice", "compact_snow", "dry_asphalt"]
    # Deterministic (every run gives the same figures): 3 x the worst road's, slip RMS 3.7e-6
    # (dry asphalt) and PD share 8.9e-5, 2026-12-17.
    for seg in summary["segments"]:
        assert seg["slip_rms_error"] <= 1e-5, seg
        assert seg["pd_share"] <= 2.5e-4, seg


def test_paper_fidelity_pd_alone_is_at_least_five_times_worse_on_every_road(paper_runs):
    nffc = paper_runs["nffc+pd"][1]["segments"]
    pd = paper_runs["pd"][1]["segments"]
    for a, b in zip(nffc, pd, strict=False):
        assert b["slip_rms_error"] >= 5 * a["slip_rms_error"], (a, b)


def test_rig_fidelity_tracks_within_3_x_its_measured_error_and_never_locks_the_wheel_above_min_speed(rig_run):
    summary = rig_run[1]
    # Deterministic: 3 x the worst road's slip RMS, 0.0065 (dry asphalt), and the estimator's
    # 0.0012, 2026-12-17; the wheel never locks (the largest slip in ABS 0.30).
    for seg in summary["segments"]:
        assert seg["slip_rms_error"] <= 0.019, seg
    assert summary["max_slip_while_abs"] < 0.9
    assert summary["estimator"]["slip_rms_error"] < 0.0036


def test_run_folder_has_summary_trace_and_the_papers_figures(paper_runs):
    folder, summary = paper_runs["nffc+pd"]
    for key in ("controller", "fidelity", "cycles", "duration_s", "stop_distance_m", "segments"):
        assert key in summary
    assert summary["controller"] == "nffc+pd" and summary["fidelity"] == "paper"
    for seg in summary["segments"]:
        assert set(seg) >= {"road", "t_start_s", "t_end_s", "slip_ref", "slip_rms_error", "pd_share"}
    header = (folder / "trace.csv").read_text().splitlines()[0].split(",")
    for col in ("t_s", "wheel_omega_radps", "road_omega_radps", "slip_true", "slip_est", "slip_ref",
                "e", "e_dot", "tau_c", "tau_n", "tau", "tau_brake", "brake_duty", "brake_torque_nm", "road",
                "mf_c1", "mf_c6", "mf_sigma1", "mf_sigma6"):
        assert col in header
    rows = (folder / "trace.csv").read_text().splitlines()
    assert len(rows) == summary["cycles"] + 1
    for name in ("fig5_slip.png", "fig6_control.png", "fig7_phase.png", "fig9_10_mfs.png"):
        assert (folder / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert summary["stop_distance_m"] > 0


def test_variant_learning_law_is_selectable_and_recorded(tmp_path, root):
    text = (root / "configs/paper_sim.yaml").read_text().replace("law: printed", "law: variant")
    cfg = tmp_path / "variant.yaml"
    cfg.write_text(text)
    result = run_cli("abs-hil", "simulate", "--config", str(cfg), "--out", str(tmp_path / "run"),
                     "--no-figures")
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["learning_law"] == "variant"
    assert all(seg["slip_rms_error"] <= 3.4e-5 for seg in summary["segments"])  # 3 x the worst road's 1.13e-5


@pytest.mark.parametrize("config", ["configs/paper_sim.yaml", "configs/rig_sim.yaml"])
def test_one_rk4_step_per_period_gives_the_figures_of_ten_sub_steps(config):
    import dataclasses

    from sil_harness.config import load
    from sil_harness.simulate import run

    cfg = load(config)
    assert cfg.plant.substeps == 1
    one = run(cfg)[0]
    ten = run(dataclasses.replace(cfg, plant=dataclasses.replace(cfg.plant, substeps=10)))[0]
    assert one["stop_distance_m"] == pytest.approx(ten["stop_distance_m"], rel=1e-6)
    assert one["stop_time_s"] == ten["stop_time_s"]
    for a, b in zip(one["segments"], ten["segments"], strict=False):
        assert a["slip_rms_error"] == pytest.approx(b["slip_rms_error"], rel=1e-4, abs=1e-9), a["road"]
        assert a["pd_share"] == pytest.approx(b["pd_share"], rel=1e-4, abs=1e-9), a["road"]
