"""The 1 ms HIL loop against a real rig-sim process over a real python-can bus."""

import json
import shutil
import subprocess
import sys
import time

import pytest

from helpers import ROOT, hil_config, realtime_run, record_fault, run_cli, summarizes_as_it_ran


def can_log_commands(run_dir):
    return [line.split()[2] for line in (run_dir / "can.log").read_text().splitlines() if " 100#" in line]


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """`abs-hil run` exactly as `make run` runs it: no config, no flags but --out. Run a second
    time only if a proven external stall ended the first (counted, conftest)."""
    def start():
        out = tmp_path_factory.mktemp("run") / "run"
        result = run_cli("abs-hil", "run", "--out", str(out), timeout=120)
        return result, json.loads((out / "summary.json").read_text()), out

    result, _, out = realtime_run("the default run", start)
    return result, out


def stopped(run_dir) -> dict:
    """The summary of a run that reached STOPPED: the tests below need a whole experiment."""
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["result"] == "STOPPED", summary["result"]
    return summary


@pytest.mark.realtime
def test_default_run_reaches_stopped_with_the_nffc_taking_over(default_run):
    result, out = default_run
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["result"] == "STOPPED"
    assert summary["slip_measured_against"] == "emulator truth"
    segs = {s["road"]: s for s in summary["segments"]}
    assert set(segs) == {"slip_ref", "slip_ref_stepped"}
    # 3 x the worst of 5 default runs (2026-12-17, the 2-core Intel Xeon VM): slip RMS 0.00151,
    # PD share 0.0259 (the NFFC carries nearly all of the torque).
    for seg in segs.values():
        assert seg["slip_rms_error"] < 0.0045, seg
        assert seg["pd_share"] < 0.078, seg
    assert summary["stop_distance_m"] > 5 and summary["stop_time_s"] > 1
    assert "STOPPED" in result.stdout and "run folder" in result.stdout


@pytest.mark.realtime
def test_run_folder_has_summary_traces_and_a_candump_log(default_run):
    _, out = default_run
    stopped(out)
    for name in ("summary.json", "trace.csv", "truth.csv", "can.log", "config.yaml", "emulator.json"):
        assert (out / name).exists(), name
    summary = json.loads((out / "summary.json").read_text())
    timing = summary["timing_us"]
    for key in ("wake_lateness", "round_trip", "compute"):
        assert set(timing[key]) >= {"p50", "p99", "p99.9", "max"}
    assert summary["telemetry"]["trace_rows_lost"] == 0
    # Every process's CPU per phase is measured (abs_hil.analysis.cpu), the final second included.
    assert set(summary["cpu_share"]) == {"loop", "emulator", "logger"}
    for proc, phases in summary["cpu_share"].items():
        assert 0.0 < phases["run"] < 2.0 and "last_1s_before_STOPPED" in phases, (proc, phases)
    assert {"SPIN_UP", "ABS", "FULL_BRAKE"} <= set(summary["cpu_share"]["loop"])
    assert {"SPIN_UP", "BRAKING", "FULL_BRAKE"} <= set(summary["emulator_reply_latency_us"])
    assert summary["external_stall"] is (summary["max_wake_lateness_ms"] > 20)
    # When it came, on the wall clock (matched with the stall witnesses'): within the run.
    started, ended = (out / "config.yaml").stat().st_mtime, (out / "summary.json").stat().st_mtime
    assert started < summary["max_wake_lateness_at_unix_s"] < ended
    rows = (out / "trace.csv").read_text().splitlines()
    assert len(rows) - 1 == summary["telemetry"]["trace_rows"]
    # cantools, a third-party tool, reads the log with the contract's DBC.
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(ROOT / "firmware_protocol/abs_rig.dbc")],
                             stdin=(out / "can.log").open(), capture_output=True, text=True, check=True).stdout
    assert "BrakeCommand(" in decoded and "WheelEncoders(" in decoded and "RigStatus(" in decoded


@pytest.mark.realtime
def test_replay_of_a_realtime_run_reproduces_every_command(default_run):
    _, out = default_run
    stopped(out)
    result = run_cli("abs-hil", "replay", str(out))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "every BrakeCommand identical" in result.stdout


@pytest.mark.realtime
def test_replay_detects_a_changed_command(default_run, tmp_path):
    _, out = default_run
    stopped(out)
    copy = tmp_path / "run"
    copy.mkdir()
    for name in ("config.yaml", "can.log", "trace.csv"):
        (copy / name).write_text((out / name).read_text())
    lines = (copy / "can.log").read_text().splitlines()
    i = [n for n, line in enumerate(lines) if " 100#" in line][5000]
    ts, ch, frame, d = lines[i].split()
    data = bytearray(bytes.fromhex(frame.split("#")[1]))
    data[4] ^= 0x10
    lines[i] = f"{ts} {ch} 100#{data.hex().upper()} {d}"
    (copy / "can.log").write_text("\n".join(lines) + "\n")
    result = run_cli("abs-hil", "replay", str(copy))
    assert result.returncode == 1 and "differs" in result.stdout


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory):
    runs = []
    for n in range(2):
        tmp = tmp_path_factory.mktemp(f"lockstep{n}")
        out = tmp / "run"
        result = run_cli("abs-hil", "run", "--config", str(hil_config(tmp)), "--clock", "lockstep",
                         "--quiet", "--out", str(out), timeout=120)
        assert result.returncode == 0, result.stderr[-2000:]
        runs.append(out)
    return runs


def test_two_lockstep_runs_send_identical_commands(lockstep_runs):
    a, b = (can_log_commands(r) for r in lockstep_runs)
    assert len(a) > 5000
    assert [x.split("#")[1] for x in a] == [x.split("#")[1] for x in b]
    assert (lockstep_runs[0] / "truth.csv").read_text() == (lockstep_runs[1] / "truth.csv").read_text()


def test_in_process_sil_of_the_experiment_gives_the_lockstep_hil_trajectory(lockstep_runs, tmp_path):
    out = tmp_path / "sil"
    result = run_cli("abs-hil", "simulate", "--experiment", "--out", str(out), timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert (out / "truth.csv").read_text() == (lockstep_runs[0] / "truth.csv").read_text()
    assert [x.split("#")[1] for x in can_log_commands(out)] == \
        [x.split("#")[1] for x in can_log_commands(lockstep_runs[0])]


def test_real_rig_config_sends_nothing_without_arm(tmp_path):
    out = tmp_path / "run"
    start = time.monotonic()
    result = run_cli("abs-hil", "run", "--config", "configs/rig.yaml", "--out", str(out))
    assert result.returncode == 2
    assert "drives a real rig (socketcan can0 can reach a CAN adapter); nothing was sent" in result.stderr
    assert "--arm" in result.stderr and len(result.stderr.splitlines()) == 1
    assert not out.exists()
    took_s = time.monotonic() - start
    assert took_s < 5
    record_fault("rig", "configs/rig.yaml without --arm", "nothing sent, nothing started, exit 2",
                 f"exit 2 after {took_s:.2f} s, the bus never opened, no run folder")


def test_a_lockstep_run_leaves_the_loop_and_the_emulator_at_normal_priority(tmp_path):
    """No deadlines in lockstep: at FIFO the loop and the emulator would only take cores from the rest."""
    out = tmp_path / "run"
    result = run_cli("abs-hil", "run", "--config", str(hil_config(tmp_path)), "--clock", "lockstep", "--quiet",
                     "--rerun", "off", "--out", str(out))
    assert result.returncode == 0, result.stderr
    log = (out / "emulator.log").read_text()
    assert "rig-sim realtime: scheduler slice" in log and "SCHED_FIFO" not in log, log
    assert "realtime: scheduler slice" in result.stderr and "SCHED_FIFO" not in result.stderr, result.stderr


def test_a_stopped_run_ends_with_the_safe_command_too(lockstep_runs):
    from firmware_protocol.codec import BRAKE_COMMAND
    from firmware_protocol.frames import Request
    commands = [BRAKE_COMMAND.decode(bytes.fromhex(x.split("#")[1])) for x in can_log_commands(lockstep_runs[0])]
    last_full_brake = max(i for i, c in enumerate(commands) if c.request is Request.FULL_BRAKE)
    assert [c.request for c in commands[last_full_brake + 1:]] == [Request.RELEASE] * 5
    assert all(c.brake_duty == 0 and c.drive_duty == 0 for c in commands[last_full_brake + 1:])


@pytest.mark.parametrize("cut", ["half the lines", "mid-line"])
def test_replay_of_a_log_cut_short_fails_and_says_how_much_it_checked(lockstep_runs, tmp_path, cut):
    run = lockstep_runs[0]
    copy = tmp_path / "run"
    copy.mkdir()
    for name in ("config.yaml", "trace.csv", "summary.json"):
        (copy / name).write_text((run / name).read_text())
    text = (run / "can.log").read_text()
    lines = text.splitlines(keepends=True)
    kept = "".join(lines[:len(lines) // 2])
    (copy / "can.log").write_text(kept if cut == "half the lines" else kept + lines[len(lines) // 2][:17])
    result = run_cli("abs-hil", "replay", str(copy))
    summary = json.loads((run / "summary.json").read_text())
    assert result.returncode == 1
    said = result.stdout.strip()
    assert said.startswith("replayed ") and f"cycles of a run of {summary['cycles']}, every BrakeCommand identical" \
        in said and f"{len(lines) // 2} of the {summary['telemetry']['frames']} frames the run logged" in said
    assert ("ends mid-line" in said) == (cut == "mid-line")


@pytest.mark.realtime
def test_a_realtime_run_folder_gives_its_summary_again_byte_for_byte(default_run):
    _, out = default_run
    summarizes_as_it_ran(out)
    record = json.loads((out / "run.json").read_text())
    assert record["ran_on"]["python"] and record["loop"]["t0_unix_s"] > 0


def test_a_lockstep_run_folder_gives_its_summary_again_and_write_restores_it(lockstep_runs, tmp_path):
    summarizes_as_it_ran(lockstep_runs[0])
    copy = tmp_path / "copy"
    shutil.copytree(lockstep_runs[0], copy)
    written = (copy / "summary.json").read_text()
    (copy / "summary.json").unlink()
    result = run_cli("abs-hil", "summarize", str(copy), "--write")
    assert result.returncode == 0 and (copy / "summary.json").read_text() == written == result.stdout


def test_a_real_rig_run_without_truth_is_summarized_from_the_controllers_estimate(lockstep_runs, tmp_path):
    copy = tmp_path / "rig-run"
    shutil.copytree(lockstep_runs[0], copy)
    (copy / "truth.csv").unlink()  # what a real rig's run folder lacks
    result = run_cli("abs-hil", "summarize", str(copy))
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["truth"].startswith("none: no truth.csv") and "summary_error" not in summary
    assert summary["slip_measured_against"] == "controller estimate"
    assert summary["stop_measured_by"] == "controller estimate"


def test_summarize_refuses_a_folder_that_is_not_a_run_in_one_line(tmp_path):
    result = run_cli("abs-hil", "summarize", str(tmp_path))
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert f"{tmp_path / 'config.yaml'} not found: DIR must be the folder of an abs-hil run" in result.stderr
