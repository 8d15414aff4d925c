"""The Rerun recording of a run, read back with Rerun's own reader."""

import numpy as np
import pytest
from rerun.chunk import RrdReader

from abs_hil.records.trace import read_csv
from firmware_protocol.frames import FirmwareState

from helpers import ROOT, RigSimProcess, free_port, hil_config, run_cli
from recordings import series, timed_series

STATE_INDEX = {state.name: int(state) for state in FirmwareState}


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dash")
    cfg = hil_config(tmp)
    out = tmp / "run"
    result = run_cli("abs-hil", "run", "--config", str(cfg), "--clock", "lockstep", "--quiet", "--out", str(out),
                     timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    return out


@pytest.mark.parametrize("entity, column, scale", [
    ("/slip/estimated", "slip_est", 1.0), ("/slip/reference", "slip_ref", 1.0),
    ("/speed/road_kmh", "road_speed_mps", 3.6), ("/control/tau_c", "tau_c", 1.0),
    ("/control/tau_n", "tau_n", 1.0), ("/control/brake_duty", "brake_duty", 1.0),
    ("/nffc/centre/1", "mf_c1", 1.0), ("/nffc/weight/f22", "f22", 1.0),
    ("/health/round_trip_us", "rtt_us", 1.0),
])
def test_each_time_series_has_one_row_per_cycle_equal_to_the_trace(lockstep_run, entity, column, scale):
    trace = read_csv(lockstep_run / "trace.csv")
    values = series(lockstep_run / "run.rrd", entity)
    assert len(values) == len(trace["k"])
    np.testing.assert_allclose(values, trace[column] * scale, rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize("entity, column, scale", [
    ("/slip/true", "slip", 1.0), ("/speed/road_true_kmh", "road_speed_mps", 3.6),
    ("/control/brake_torque_nm", "brake_torque_nm", 1.0), ("/rig/brake_duty", "brake_duty", 1.0),
    ("/rig/drive_duty", "drive_duty", 1.0), ("/rig/state", "state", 1.0),
])
def test_the_emulator_logs_its_truth_into_the_recording_one_row_per_tick(lockstep_run, entity, column, scale):
    truth = read_csv(lockstep_run / "truth.csv")
    assert not (lockstep_run / "truth.rrd").exists()  # folded into run.rrd at the end
    t, values = timed_series(lockstep_run / "run.rrd", entity, "firmware_time")
    np.testing.assert_allclose(t, truth["t_s"], atol=1e-6)
    expected = np.array([STATE_INDEX[s] for s in truth["state"]]) if column == "state" else truth[column] * scale
    np.testing.assert_allclose(values, expected, rtol=1e-8, atol=1e-9)


def test_the_truth_is_on_the_controllers_timeline_beside_its_estimate(lockstep_run):
    trace = read_csv(lockstep_run / "trace.csv")
    t, true_slip = timed_series(lockstep_run / "run.rrd", "/slip/true")
    i = np.clip(np.searchsorted(t, trace["t_s"] - 1e-9), 0, len(t) - 1)
    abs_phase = trace["phase"] == "ABS"
    assert np.nanmax(np.abs(true_slip[i][abs_phase] - trace["slip_est"][abs_phase])) < 0.03


def test_sil_writes_the_same_recording(tmp_path):
    out = tmp_path / "sil"
    result = run_cli("abs-hil", "simulate", "--no-figures", "--out", str(out))
    assert result.returncode == 0, result.stderr
    trace = read_csv(out / "trace.csv")
    for entity, column in (("/slip/true", "slip_true"), ("/control/tau", "tau")):
        np.testing.assert_allclose(series(out / "run.rrd", entity), trace[column], rtol=1e-8, atol=1e-9)


def test_show_names_a_missing_recording(tmp_path):
    result = run_cli("abs-hil", "show", str(tmp_path))
    assert result.returncode == 2 and "run.rrd not found" in result.stderr


def coloured_pixels_in_lower_half(image) -> int:
    hsv = np.asarray(image.convert("HSV"))
    lower = hsv[hsv.shape[0] // 2:]
    return int(np.count_nonzero((lower[..., 1] > 100) & (lower[..., 2] > 80)))


@pytest.mark.slow
def test_web_viewer_on_loopback_shows_the_dashboard_plots_in_headless_chromium(lockstep_run, tmp_path):
    import subprocess
    import time

    from PIL import Image

    import cdp
    from helpers import BIN

    if cdp.CHROMIUM is None:
        pytest.skip("Debian's chromium is not installed (make test installs it when run as root)")
    web, grpc = cdp.free_tcp_port(), cdp.free_tcp_port()
    show = subprocess.Popen([str(BIN / "abs-hil"), "show", str(lockstep_run), "--web", "--web-port", str(web),
                             "--grpc-port", str(grpc)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    browser = None
    try:
        url = show.stdout.readline().split("web viewer: ")[1].split(" ")[0]
        assert url.startswith("http://127.0.0.1:")
        browser = cdp.Browser()
        browser.call("Page.navigate", url=url)
        shot = tmp_path / "dashboard.png"
        # The wasm viewer takes about 20 s to start under software rendering: wait for it.
        deadline = time.monotonic() + 90
        plotted = 0
        while time.monotonic() < deadline:
            time.sleep(3)
            browser.screenshot(shot)
            plotted = coloured_pixels_in_lower_half(Image.open(shot))
            if plotted > 3000:
                break
        out_dir = ROOT / "test-output"
        out_dir.mkdir(exist_ok=True)
        (out_dir / "dashboard.png").write_bytes(shot.read_bytes())
        print(f"screenshot: {out_dir / 'dashboard.png'} ({plotted} plotted pixels)")
        # The viewer's welcome page and its loading screen are grey with a few accents;
        # the dashboard's lower half is full of coloured series and the state table.
        assert plotted > 3000, "the viewer showed no plots"
    finally:
        if browser is not None:
            browser.close()
        show.terminate()
        show.wait(10)


def test_the_sliding_line_of_fig_7_is_drawn_in_the_phase_plane(lockstep_run):
    chunks = RrdReader(str(lockstep_run / "run.rrd")).stream().filter(content="/phase_plane_xy/sp_line").to_chunks()
    assert chunks, "no Sp = 0 line in the recording"


def test_an_emulator_the_controller_did_not_start_logs_no_truth_and_the_run_is_whole(tmp_path):
    # As against the real rig, or a third-party emulator: nobody passes it the recording id.
    port = free_port()
    cfg = hil_config(tmp_path, port, emulator__start=False)
    out = tmp_path / "run"
    with RigSimProcess("--clock", "lockstep", port=port, out=tmp_path / "rig") as rig:
        result = run_cli("abs-hil", "run", "--config", str(cfg), "--clock", "lockstep", "--quiet", "--out", str(out),
                         timeout=120)
        assert rig.stop() == 0
    assert result.returncode == 0, result.stderr[-2000:]
    assert not (out / "truth.rrd").exists() and not (tmp_path / "rig" / "truth.rrd").exists()
    assert len(series(out / "run.rrd", "/slip/true")) == 0
    assert len(series(out / "run.rrd", "/slip/estimated")) == len(read_csv(out / "trace.csv")["k"])
