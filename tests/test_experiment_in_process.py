"""The in-process experiment (simulate --experiment, a campaign's runs): one process, its
files written by a thread of it, and whole."""

import json
import threading
import time

import psutil

from abs_hil.config import HilConfig
from abs_hil.records.trace import read_csv
from abs_hil.runtime.rerun_options import RERUN_OFF
from rig_sim.config import EmulatorConfig
from sil_harness.experiment import run_experiment


def test_the_in_process_experiment_starts_no_logger_process_and_its_files_are_whole(tmp_path):
    children, done = set(), threading.Event()

    def watch():
        me = psutil.Process()
        while not done.is_set():
            for child in me.children(recursive=True):
                try:
                    children.add(" ".join(child.cmdline()))
                except psutil.Error:
                    pass
            time.sleep(0.01)

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        code = run_experiment(HilConfig(), EmulatorConfig(), tmp_path / "run", rerun=RERUN_OFF).code
    finally:
        done.set()
        watcher.join()
    assert code == 0
    assert not [c for c in children if "abs_hil.runtime.logger" in c], children
    out = tmp_path / "run"
    summary = json.loads((out / "summary.json").read_text())
    telemetry = json.loads((out / "telemetry.json").read_text())
    assert summary["result"] == "STOPPED"
    assert telemetry["trace_rows"] == summary["cycles"] == len(read_csv(out / "trace.csv")["k"])
    assert telemetry["trace_rows_lost"] == 0 and telemetry["frames_lost"] == 0
    assert sum(1 for _ in (out / "can.log").open()) == telemetry["frames"] > 2 * summary["cycles"]
    assert "peak_rss_mb" not in telemetry and telemetry["process_peak_rss_mb"] > 0  # a thread has no RSS of its own
    assert not (out / "trace.csv.part").exists()
