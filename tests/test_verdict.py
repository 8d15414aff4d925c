"""Verdicts: a config's `expect:` block judged against the run's summary, exit 5 when it
fails (a fault stays 1), the figures and bounds in summary.json, and JUnit XML that CI reads."""

import io
import json
import signal
import subprocess
import time
import xml.etree.ElementTree as ET

import pytest

from abs_hil.analysis.verdict import checks, judge
from abs_hil.config import Expectations
from abs_hil.endings import ENDINGS, Ending, ending_of
from abs_hil.safety.supervisor import FaultKind
from sil_harness.campaign import PlainProgress

from helpers import BIN, ROOT, hil_config, run_cli, summarizes_as_it_ran

SUMMARY = {
    "result": "STOPPED", "cycles": 8000, "missed_cycles": 8, "fault": None, "stop_distance_m": 14.6,
    "stop_distance_ratio": 1.002,
    "segments": [{"road": "slip_ref", "slip_rms_error": 0.0004, "pd_share": 0.026, "chatter_nm": 0.2},
                 {"road": "slip_ref_stepped", "slip_rms_error": 0.0011, "pd_share": 0.025, "chatter_nm": 0.21}],
}


def by_name(summary, **expect):
    return {c.name: c for c in checks(summary, Expectations(**expect))}


def test_each_bound_holds_at_the_figure_and_fails_just_above_it():
    held = by_name(SUMMARY, result="STOPPED", slip_rms_max=0.0011, pd_share_max=0.026, chatter_max_nm=0.21,
                   stop_ratio_max=1.002, missed_per_1000_max=1.0, faults_allowed=())
    assert all(c.passed for c in held.values()), held
    assert set(held) == {"result", "slip_rms[slip_ref]", "slip_rms[slip_ref_stepped]", "pd_share[slip_ref]",
                         "pd_share[slip_ref_stepped]", "chatter_nm[slip_ref]", "chatter_nm[slip_ref_stepped]",
                         "stop_ratio", "missed_per_1000", "fault"}
    failed = by_name(SUMMARY, result="FAULT", slip_rms_max=0.00109, stop_ratio_max=1.0019, missed_per_1000_max=0.99)
    assert [n for n, c in failed.items() if not c.passed] == ["result", "slip_rms[slip_ref_stepped]", "stop_ratio",
                                                              "missed_per_1000"]
    assert failed["slip_rms[slip_ref]"].passed and failed["missed_per_1000"].figure == 1.0


def test_a_figure_the_run_cannot_give_fails_and_says_why():
    real_rig = {**SUMMARY, "stop_distance_ratio": None, "ideal_model": None}
    assert "no ideal stop" in by_name(real_rig, stop_ratio_max=2.0)["stop_ratio"].why
    sil = {k: v for k, v in SUMMARY.items() if k not in ("result", "fault", "missed_cycles")}
    got = by_name(sil, result="STOPPED", missed_per_1000_max=5.0)
    assert not got["result"].passed and "no ending" in got["result"].why
    assert not got["missed_per_1000"].passed and "no missed cycles" in got["missed_per_1000"].why
    early = {**SUMMARY, "segments": []}
    assert not by_name(early, slip_rms_max=1.0)["slip_rms"].passed
    assert not by_name(SUMMARY, slip_rms_max_by_phase={"dry": 1.0})["slip_rms[dry]"].passed


def test_a_fault_is_allowed_only_by_its_kind_and_an_empty_block_gives_no_verdict():
    faulted = {**SUMMARY, "result": "FAULT: replies lost", "fault": {"kind": "replies_lost"}}
    assert by_name(faulted, faults_allowed=("replies_lost",))["fault"].passed
    assert not by_name(faulted, faults_allowed=("overspeed",))["fault"].passed
    assert judge(SUMMARY, Expectations()) is None


def test_the_ending_is_judged_as_data_and_every_ending_can_be_expected():
    # The result sentences of these endings ("interrupted by SIGINT ...", "FAULT: no STOPPED
    # within ...") never began with the ending's name, so the first-word match could not pass.
    for kind, ending in ((None, "STOPPED"), (FaultKind.INTERRUPTED, "INTERRUPTED"), (FaultKind.TIMEOUT, "TIMEOUT"),
                         (FaultKind.FIRMWARE_SAFE, "FAULT")):
        fault = None if kind is None else {"kind": kind.value, "detail": "", "cycle": 12}
        summary = {**SUMMARY, "ending": ending, "result": "whatever the sentence says", "fault": fault}
        assert [e for e in ENDINGS if by_name(summary, result=e)["result"].passed] == [ending]


def test_every_fault_kind_but_interrupted_and_timeout_ends_a_run_as_fault():
    own = {FaultKind.INTERRUPTED: Ending.INTERRUPTED, FaultKind.TIMEOUT: Ending.TIMEOUT}
    assert {k: ending_of(k.value) for k in FaultKind} == {k: own.get(k, Ending.FAULT) for k in FaultKind}
    assert ending_of(None) is Ending.STOPPED


def test_a_summary_from_before_runs_had_an_ending_is_judged_on_its_fault():
    old = {**SUMMARY, "result": "interrupted by SIGINT in BRAKING", "fault": {"kind": "interrupted"}}
    assert "ending" not in old and by_name(old, result="INTERRUPTED")["result"].passed
    assert not by_name(old, result="STOPPED")["result"].passed


def test_an_expected_result_that_is_not_an_ending_is_refused_at_load_exit_2(tmp_path):
    result = run_cli("abs-hil", "run", "--config", str(hil_config(tmp_path)), "--set", "expect.result=STOPED",
                     "--out", str(tmp_path / "run"))
    assert result.returncode == 2
    line, = result.stderr.strip().splitlines()
    assert "'STOPED' is not an ending, allowed: STOPPED, FAULT, INTERRUPTED, TIMEOUT" in line
    assert not (tmp_path / "run").exists()  # refused before anything started


def test_expect_interrupted_passes_on_a_sigint_run_which_still_exits_3(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([str(BIN / "abs-hil"), "run", "--config", str(hil_config(tmp_path)), "--clock", "lockstep",
                             "--quiet", "--rerun", "off", "--out", str(out), "--set", "expect.result=INTERRUPTED"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(4.0)  # start-up (about 2 s here) and well into the spin-up, which lasts about 8 s in lockstep
    proc.send_signal(signal.SIGINT)
    _stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 3, stderr
    summary = json.loads((out / "summary.json").read_text())
    record = json.loads((out / "run.json").read_text())
    assert summary["ending"] == record["ending"] == "INTERRUPTED" and summary["fault"]["kind"] == "interrupted"
    assert summary["verdict"] == {"pass": True, "checks": [
        {"name": "result", "pass": True, "figure": "INTERRUPTED", "bound": "INTERRUPTED"}]}


def lockstep_run(tmp_path, *sets, junit=True):
    out = tmp_path / "run"
    args = ["run", "--config", str(hil_config(tmp_path)), "--clock", "lockstep", "--quiet", "--rerun", "off",
            "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    if junit:
        args += ["--junit", str(tmp_path / "junit.xml")]
    return run_cli("abs-hil", *args), out


def test_a_run_that_stops_but_misses_its_expectations_exits_5_and_says_which_last(tmp_path):
    # 1e-5: far below the ~0.001 slip RMS of a lockstep run (docs/results.md); 0.05: far above.
    result, out = lockstep_run(tmp_path, "expect.result=STOPPED", "expect.slip_rms_max=0.05",
                               "expect.slip_rms_max_by_phase.slip_ref_stepped=0.00001")
    assert result.returncode == 5, result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("abs-hil run: expectations failed: slip_rms[slip_ref_stepped] ") and "bound 1e-05" in last
    verdict = json.loads((out / "summary.json").read_text())["verdict"]
    assert verdict["pass"] is False
    assert [(c["name"], c["pass"]) for c in verdict["checks"]] == [  # the phase's own bound, not the general one
        ("result", True), ("slip_rms[slip_ref]", True), ("slip_rms[slip_ref_stepped]", False)]
    summarizes_as_it_ran(out)  # `abs-hil summarize` gives the same verdict from the folder
    suite = ET.parse(tmp_path / "junit.xml").getroot().find("testsuite")
    cases = suite.findall("testcase")
    assert len(cases) == 1 + len(verdict["checks"]) and suite.get("failures") == "1"
    assert [c.get("name") for c in cases if c.find("failure") is not None] == ["expect slip_rms[slip_ref_stepped]"]


def test_a_run_that_meets_its_expectations_exits_0(tmp_path):
    result, out = lockstep_run(tmp_path, "expect.result=STOPPED", "expect.slip_rms_max=0.05",
                               "expect.missed_per_1000_max=0", "expect.faults_allowed=[]")
    assert result.returncode == 0, result.stderr
    assert json.loads((out / "summary.json").read_text())["verdict"]["pass"] is True
    assert "expectations: all met (5 of 5 held)" in result.stdout
    assert ET.parse(tmp_path / "junit.xml").getroot().find("testsuite").get("failures") == "0"


def test_a_fault_stays_exit_1_whatever_the_expectations(tmp_path):
    result, out = lockstep_run(tmp_path, "experiment.max_duration_s=1", "expect.result=STOPPED")
    assert result.returncode == 1, result.stderr
    verdict = json.loads((out / "summary.json").read_text())["verdict"]
    # no STOPPED within the time limit: the ending TIMEOUT, a fault's exit code
    assert verdict["checks"][0]["name"] == "result" and verdict["checks"][0]["figure"] == "TIMEOUT"


def test_a_sil_run_that_misses_its_expectations_exits_5(tmp_path):
    result = run_cli("abs-hil", "simulate", "--no-figures", "--rerun", "off", "--out", str(tmp_path / "sim"),
                     "--set", "expect.stop_ratio_max=0.5")
    assert result.returncode == 5, result.stderr
    assert "expectations failed: stop_ratio " in result.stderr.strip().splitlines()[-1]


def test_progress_off_a_terminal_is_plain_lines_never_carriage_returns():
    stream = io.StringIO()
    bar = PlainProgress(3, 0, every_s=0.0, stream=stream)
    for _ in range(3):
        bar.set_postfix(failed=0)
        bar.update(1)
    assert "\r" not in stream.getvalue()
    assert stream.getvalue().splitlines()[-1].startswith("campaign: 3/3 runs, failed 0, ")


CAMPAIGN = """name: verdicts
kind: sil
base: {base}
expect: {{stop_ratio_max: 1.5}}
runs:
  - {{label: met}}
  - {{label: missed, expect.stop_ratio_max: 0.5}}
"""


@pytest.mark.slow
def test_a_campaign_judges_each_run_exits_5_and_writes_junit_with_plain_progress(tmp_path):
    spec = tmp_path / "c.yaml"
    spec.write_text(CAMPAIGN.format(base=ROOT / "configs" / "paper_sim.yaml"))
    result = run_cli("abs-hil", "campaign", str(spec), "--workers", "1", "--out", str(tmp_path / "out"),
                     "--junit", str(tmp_path / "junit.xml"), timeout=300)
    assert result.returncode == 5, result.stderr
    assert "1 runs failed their expectations: missed" in result.stderr
    assert "\r" not in result.stderr and "campaign: 2/2 runs" in result.stderr  # stderr is a pipe here
    cases = ET.parse(tmp_path / "junit.xml").getroot().find("testsuite").findall("testcase")
    failing = [(c.get("classname"), c.get("name")) for c in cases if c.find("failure") is not None]
    assert failing == [("missed (expect.stop_ratio_max=0.5)", "expect stop_ratio")]
    assert len(cases) == 4  # two runs, each with its case and one expectation


@pytest.mark.slow
def test_a_soak_whose_runs_miss_their_expectations_exits_5_with_a_junit_case_per_run(tmp_path):
    # One lockstep run (the last run finishes after the 3 s): its slip RMS, about 0.001, over 1e-5.
    result = run_cli("abs-hil", "soak", "--minutes", "0.05", "--clock", "lockstep", "--config",
                     str(hil_config(tmp_path)), "--set", "expect.slip_rms_max=0.00001", "--out", str(tmp_path / "soak"),
                     "--junit", str(tmp_path / "junit.xml"), timeout=300)
    assert result.returncode == 5, result.stderr
    assert "runs failed their expectations" in result.stderr
    cases = ET.parse(tmp_path / "junit.xml").getroot().find("testsuite").findall("testcase")
    runs = {c.get("classname") for c in cases}
    assert len(runs) >= 1 and all(any(c.get("name") == "run" for c in cases if c.get("classname") == r) for r in runs)
    assert {c.get("name") for c in cases if c.find("failure") is not None} == {"expect slip_rms[slip_ref]",
                                                                              "expect slip_rms[slip_ref_stepped]"}
