"""`abs-hil campaign` on a real Dask cluster: expansion, results, resume, retries, determinism."""

import csv
import json
import os
import signal
import socket
import subprocess
import time

import pytest

from firmware_protocol.yamlconfig import ConfigError
from sil_harness.campaign_run import comparable, run_one
from sil_harness.campaign_spec import load_campaign

from helpers import BIN, ROOT, run_cli

SMALL = """name: small
kind: sil
base: {base}
grid:
  controller.kp_nm: [40.0, 60.0]
runs:
  - {{label: NFFC+PD, controller.mode: nffc+pd}}
  - {{label: PD alone, controller.mode: pd}}
"""


def small_campaign(tmp_path, runs_extra: str = "") -> str:
    path = tmp_path / "small.yaml"
    path.write_text(SMALL.format(base=ROOT / "configs" / "paper_sim.yaml") + runs_extra)
    return str(path)


def test_a_grid_times_a_list_is_one_run_per_combination_keyed_by_its_effective_config(tmp_path):
    campaign = load_campaign(small_campaign(tmp_path, "  - {label: again, controller.mode: pd}\n"))
    assert len(campaign.runs) == 4  # the repeated PD runs have the same effective config: one id
    assert len({r.id for r in campaign.runs}) == 4
    assert {r.label for r in campaign.runs} == {"NFFC+PD", "PD alone"}
    assert load_campaign(small_campaign(tmp_path)).runs == campaign.runs  # the id is the config's, not the order's


@pytest.mark.parametrize("text, message", [
    ("name: x\nkind: sil\nbase: {base}\ngrid:\n  controller.kp_gain: [1]\n", "controller.kp_gain: unknown key"),
    ("name: x\nkind: sil\nbase: {base}\ngrid:\n  controller.kp_nm: [-5]\n", "kp_nm=-5 is out of range"),
    ("name: x\nkind: cloud\nbase: {base}\n", "kind: 'cloud' is not allowed"),
    ("name: x\nkind: experiment\ngrid:\n  controller.kp_nm: [1]\n", "an experiment's keys start with 'hil.'"),
    ("name: x\nbase: {base}\nseeds: [1]\n", "seeds: unknown key"),
])
def test_a_bad_campaign_file_is_refused_in_one_line_naming_the_key(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text.format(base=ROOT / "configs" / "paper_sim.yaml"))
    with pytest.raises(ConfigError, match=message) as raised:
        load_campaign(str(path))
    assert "\n" not in str(raised.value) and str(path) in str(raised.value)


def test_campaign_with_a_bad_file_exits_2_in_one_line(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("kind: cloud\n")
    result = run_cli("abs-hil", "campaign", str(path), "--out", str(tmp_path / "out"))
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert not (tmp_path / "out").exists()


def test_a_grid_too_large_is_refused_in_one_line_naming_its_count_before_anything_is_built(tmp_path):
    import time

    from sil_harness.campaign_spec import MAX_RUNS
    values = ", ".join(str(v) for v in range(2000))
    path = tmp_path / "huge.yaml"
    path.write_text(f"kind: sil\nbase: {ROOT / 'configs' / 'paper_sim.yaml'}\ngrid:\n  controller.kp_nm: [{values}]\n"
                    f"  controller.kd_nms: [{values}]\n  controller.nffc.learning.delta: [{values}]\n")
    start = time.monotonic()
    result = run_cli("abs-hil", "campaign", str(path), "--out", str(tmp_path / "out"))
    took_s = time.monotonic() - start
    assert result.returncode == 2 and result.stderr.strip().splitlines() == [
        f"abs-hil campaign: {path}: 8,000,000,000 runs (2000 x 2000 x 2000 grid values x 1 listed runs), more than "
        f"the limit {MAX_RUNS:,}: shrink the grid or raise --max-runs"]
    assert took_s < 10 and not (tmp_path / "out").exists()  # counted, not built: it once ran past 30 s silently
    small = run_cli("abs-hil", "campaign", small_campaign(tmp_path), "--max-runs", "1", "--out", str(tmp_path / "o"))
    assert small.returncode == 2 and "more than the limit 1:" in small.stderr
    assert f"(default {MAX_RUNS}," in run_cli("abs-hil", "campaign", "--help").stdout.replace("\n", " ").replace(
        "  ", " ")


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("campaign")
    out = tmp / "out"
    result = run_cli("abs-hil", "campaign", small_campaign(tmp), "--workers", "2", "--quiet", "--out", str(out),
                     timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return tmp, out, result.stdout


@pytest.mark.slow
def test_a_local_cluster_runs_every_run_and_writes_the_table_the_parquet_and_the_report(finished):
    _, out, stdout = finished
    assert "4 of 4 runs done (0 from before), 0 failed" in stdout and "on 2 workers" in stdout
    assert len(list((out / "runs").glob("*.json"))) == 4 and (out / "campaign.yaml").exists()
    import pyarrow.parquet as pq
    table = pq.read_table(out / "results.parquet").to_pylist()
    assert len(table) == 4 and {r["controller"] for r in table} == {"nffc+pd", "pd"}
    pd_rows = [r for r in table if r["controller"] == "pd"]
    nffc_rows = [r for r in table if r["controller"] == "nffc+pd"]
    assert max(r["slip_rms_mean"] for r in nffc_rows) < min(r["slip_rms_mean"] for r in pd_rows)  # as in Fig. 5
    assert (out / "report.png").stat().st_size > 10_000 and (out / "results.csv").read_text().count("\n") == 5


@pytest.mark.slow
def test_the_report_is_redrawn_from_the_table_alone(finished):
    _, out, _ = finished
    (out / "report.png").unlink()
    result = run_cli("abs-hil", "campaign", "--report", str(out))
    assert result.returncode == 0 and (out / "report.png").exists(), result.stderr


@pytest.mark.slow
def test_the_same_run_gives_the_same_summary_alone_and_in_a_campaign(finished):
    tmp, out, _ = finished
    run = load_campaign(small_campaign(tmp)).runs[0]
    in_campaign = json.loads((out / "runs" / f"{run.id}.json").read_text())["summary"]
    assert comparable(run_one(run.kind, run.data)) == comparable(in_campaign)


@pytest.mark.slow
def test_an_interrupted_campaign_run_again_skips_what_is_done_and_runs_the_rest(finished):
    tmp, out, _ = finished
    kept = sorted((out / "runs").glob("*.json"))
    lost = kept.pop()
    lost.unlink()
    before = {p: p.stat().st_mtime_ns for p in kept}
    result = run_cli("abs-hil", "campaign", small_campaign(tmp), "--workers", "1", "--quiet", "--out", str(out),
                     timeout=300)
    assert result.returncode == 0 and "4 of 4 runs done (3 from before)" in result.stdout, result.stdout
    assert lost.exists() and {p: p.stat().st_mtime_ns for p in kept} == before


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_a_separate_scheduler_and_worker_processes_survive_a_killed_worker(tmp_path):
    from dask.distributed import Client
    port = _free_tcp_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        time.sleep(1.0)
        procs.append(subprocess.Popen([str(BIN / "dask"), "worker", address, "--nworkers", "2", "--nthreads", "1",
                                       "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
            victim = next(iter(client.run(os.getpid).values()))  # one worker process (its nanny restarts it)
        text = SMALL.format(base=ROOT / "configs" / "paper_sim.yaml").replace("[40.0, 60.0]",
                                                                              "[30.0, 40.0, 50.0, 60.0, 70.0, 80.0]")
        (tmp_path / "c.yaml").write_text(text)
        out = tmp_path / "out"
        campaign = subprocess.Popen([str(BIN / "abs-hil"), "campaign", str(tmp_path / "c.yaml"), "--cluster", address,
                                     "--quiet", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True, cwd=ROOT)
        deadline = time.monotonic() + 120
        while not list((out / "runs").glob("*.json")) and time.monotonic() < deadline:
            time.sleep(0.05)
        os.kill(victim, signal.SIGKILL)  # mid-campaign: it holds a run
        stdout, stderr = campaign.communicate(timeout=300)
        assert campaign.returncode == 0, stdout + stderr
        assert "12 of 12 runs done" in stdout and "0 failed" in stdout, stdout
        retried = json.loads((out / "retried.json").read_text())["runs"]
        assert len(retried) >= 1, stdout
        with open(out / "results.csv", newline="") as fh:
            assert sum(row["retried"] == "True" for row in csv.DictReader(fh)) == len(retried)
    finally:
        for proc in reversed(procs):
            proc.send_signal(signal.SIGINT)
        for proc in procs:
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()


SHIPPED = {"gain_sweep": 27, "paper_comparison": 3, "experiment_glitches": 4, "hil_tuning": 81, "rig_sim_tuning": 243,
           "retune_on_plant": 27}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_the_shipped_campaigns_load_and_expand(name):
    campaign = load_campaign(str(ROOT / "configs" / "campaigns" / f"{name}.yaml"))
    assert len(campaign.runs) == SHIPPED[name]
