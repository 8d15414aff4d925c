"""`abs-hil report`: one HTML page that opens offline in a real browser with every figure
rendered, the verdict, the config and where the run ran."""

import json
import re
import shutil
import time

import pytest

from abs_hil.analysis.report import series_report

from helpers import hil_config, run_cli


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    out = tmp / "run"
    result = run_cli("abs-hil", "run", "--config", str(hil_config(tmp)), "--clock", "lockstep", "--quiet",
                     "--rerun", "off", "--set", "expect.slip_rms_max=0.05", "--set", "expect.stop_ratio_max=0.5",
                     "--out", str(out))
    assert result.returncode == 5, result.stderr  # the stop ratio fails: the page must show a failure
    return out


def test_the_report_is_one_offline_page_with_the_verdict_config_and_provenance(run_dir):
    result = run_cli("abs-hil", "report", str(run_dir))
    assert result.returncode == 0, result.stderr
    page = (run_dir / "report.html").read_text()
    assert not re.search(r"(src|href)=\"(https?:)?//", page)  # nothing fetched from elsewhere
    assert page.count('src="data:image/png;base64,') == 5
    assert '<span class="fail">FAIL</span>' in page and "stop_ratio" in page and "slip_rms[slip_ref]" in page
    record = json.loads((run_dir / "run.json").read_text())
    assert f"commit {record['ran_on']['commit']}" in page and record["ran_on"]["host"] in page
    assert "spin_up_speed_kmh: 70.0" in page  # the config, as the folder holds it


def test_every_figure_renders_in_headless_chromium(run_dir, tmp_path):
    import cdp
    if cdp.CHROMIUM is None:
        pytest.skip("Debian's chromium is not installed (make test installs it when run as root)")
    assert run_cli("abs-hil", "report", str(run_dir), "--out", str(tmp_path / "r.html")).returncode == 0
    browser = cdp.Browser(width=1200, height=1000)
    try:
        browser.call("Page.enable")
        browser.call("Page.navigate", url=f"file://{tmp_path / 'r.html'}")
        deadline = time.monotonic() + 20
        images = []
        while time.monotonic() < deadline:
            images = browser.evaluate("Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth])")
            if images and all(done and width > 0 for _, done, width in images):
                break
            time.sleep(0.2)
    finally:
        browser.close()
    assert [alt for alt, _, _ in images] == ["slip", "speeds", "torque", "weights", "timing"]
    assert all(done and width >= 1000 for _, done, width in images), images  # 10 in at 100 dpi


def test_a_campaign_folder_gets_a_row_per_run_with_its_verdict(run_dir, tmp_path):
    summary = json.loads((run_dir / "summary.json").read_text())
    runs = tmp_path / "campaign" / "runs"
    runs.mkdir(parents=True)
    for n, label in enumerate(("NFFC+PD", "PD alone")):
        record = {"id": f"id{n}", "label": label, "kind": "experiment", "overrides": {"hil.controller.mode": label},
                  "summary": summary}
        (runs / f"id{n}.json").write_text(json.dumps(record))
    page = series_report(tmp_path / "campaign")
    assert page.count("<tr>") == 3 and "PD alone" in page and page.count('class="fail"') == 2


def test_a_folder_that_is_no_run_is_refused_in_one_line(tmp_path):
    result = run_cli("abs-hil", "report", str(tmp_path))
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "neither a run's folder" in result.stderr
    shutil.rmtree(tmp_path)
    result = run_cli("abs-hil", "report", str(tmp_path))
    assert result.returncode == 2 and "not a folder" in result.stderr
