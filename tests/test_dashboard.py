"""The Rerun recording of a run, read back with Rerun's own reader."""

import numpy as np
import pytest
from rerun.chunk import RrdReader

from abs_hil.trace import read_csv
from helpers import ROOT, hil_config, run_cli


def series(rrd, entity):
    chunks = RrdReader(str(rrd)).stream().filter(content=entity, is_static=False,
                                                 components="Scalars:scalars").to_chunks()
    times, values = [], []
    for chunk in chunks:
        batch = chunk.to_record_batch()
        times.extend(batch.column("time").cast("int64").to_pylist())  # nanoseconds
        values.extend(v[0] for v in batch.column("Scalars:scalars").to_pylist())
    return np.array(values)[np.argsort(np.array(times), kind="stable")]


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


def test_true_slip_from_the_emulator_is_in_the_recording(lockstep_run):
    trace = read_csv(lockstep_run / "trace.csv")
    true_slip = series(lockstep_run / "run.rrd", "/slip/true")
    assert len(true_slip) == len(trace["k"])
    abs_phase = trace["phase"] == "ABS"
    assert np.nanmax(np.abs(true_slip[abs_phase] - trace["slip_est"][abs_phase])) < 0.05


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
