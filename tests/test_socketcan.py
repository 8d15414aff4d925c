"""The SocketCAN paths over a real kernel CAN stack: vcan0, vcan1 and a vcan called can0.

These machines' kernel has no SocketCAN, so the scenarios run inside a user-mode Linux
kernel (tests/socketcan/run-in-uml.sh), all in one guest boot (tests/socketcan/guest_suite.sh);
a host whose own kernel has vcan0, vcan1 and can0 runs them directly. The tests then read
what the scenarios left behind. The guest holds no 1 ms loop (every syscall is trapped),
so the runs are lockstep, except one realtime smoke run whose timing is not asserted.
"""

import json
import os
import shutil
import signal
import subprocess
import time

import can
import cantools
import pytest

from abs_hil.records.trace import read_csv
from firmware_protocol.codec import BRAKE_COMMAND, WHEEL_ENCODERS
from firmware_protocol.frames import Request

from helpers import ROOT, hil_config, record_fault, run_cli

# realtime too: its one boot holds a realtime smoke run, and the guest kernel (user-mode Linux)
# panicked ("Segfault with no mm") once it shared the machine with a second test worker.
pytestmark = [pytest.mark.socketcan, pytest.mark.slow, pytest.mark.realtime]  # about 2 minutes, one guest boot
SOCKETCAN = ROOT / "tests" / "socketcan"
INTERFACES = ("vcan0", "vcan1", "can0")
FOREIGN_ID = 0x7F1
CONTRACT_IDS = {0x100, 0x101, 0x110, 0x111, 0x112}


def _is_vcan(name: str) -> bool:
    """The interface is a virtual CAN device here: the suite passes --arm on can0, and on a lab
    PC a real can0 may have the rig behind it."""
    if os.path.exists(f"/sys/class/net/{name}/device") or not shutil.which("ip"):
        return False
    shown = subprocess.run(["ip", "-details", "link", "show", name], capture_output=True, text=True).stdout
    return any(line.split()[:1] == ["vcan"] for line in shown.splitlines()[1:])


def _where() -> str:
    if all(os.path.exists(f"/sys/class/net/{i}") and _is_vcan(i) for i in INTERFACES) and shutil.which("candump"):
        return "host"
    kernel = (ROOT / ".venv" / "uml" / "linux.uml").exists() or shutil.which("linux.uml")
    missing = [t for t in ("modprobe", "ip", "candump", "cansend", "cangen") if not shutil.which(t)]
    if missing or not kernel:
        needs = ", ".join(missing + ([] if kernel else ["a user-mode Linux kernel"]))
        pytest.skip(f"no SocketCAN here: this kernel has no {', '.join(INTERFACES)}, and the user-mode Linux "
                    f"guest needs {needs} (make socketcan-tools; make test runs it)")
    return "uml"


@pytest.fixture(scope="module")
def scenarios(tmp_path_factory):
    where = _where()
    out = tmp_path_factory.mktemp("socketcan")
    suite = ["bash", str(SOCKETCAN / "guest_suite.sh"), str(out)]
    cmd = suite if where == "host" else [str(SOCKETCAN / "run-in-uml.sh"), "-i", ",".join(INTERFACES), "-t", "500",
                                         *suite]
    start = time.monotonic()
    result = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    (out / "suite.txt").write_text(f"{where}: {time.monotonic() - start:.1f} s\n{result.stdout}\n{result.stderr}")
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    return out


def _summary(run_dir):
    return json.loads((run_dir / "summary.json").read_text())


def _commands(log_path):
    return [bytes(m.data) for m in can.CanutilsLogReader(str(log_path)) if m.arbitration_id == BRAKE_COMMAND.frame_id]


def _rc(path) -> int:
    return int(path.read_text())


@pytest.fixture(scope="module")
def host_lockstep_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("host-lockstep")
    result = run_cli("abs-hil", "run", "--config", str(hil_config(tmp)), "--clock", "lockstep", "--quiet",
                     "--rerun", "off", "--out", str(tmp / "run"))
    assert result.returncode == 0, result.stderr
    return tmp / "run"


def test_the_lockstep_experiment_on_vcan0_sends_the_commands_of_the_host_local_bus(scenarios, host_lockstep_run):
    d = scenarios / "vcan0"
    assert _rc(d / "rc") == 0, (d / "stderr.txt").read_text()
    assert _summary(d / "run")["result"] == "STOPPED"
    assert _commands(d / "run" / "can.log") == _commands(host_lockstep_run / "can.log")
    assert (d / "run" / "truth.csv").read_text() == (host_lockstep_run / "truth.csv").read_text()


def test_candump_records_the_run_frame_for_frame_as_the_projects_own_can_log(scenarios):
    d = scenarios / "vcan0"
    db = cantools.database.load_file(str(ROOT / "firmware_protocol" / "abs_rig.dbc"))
    dumped = list(can.CanutilsLogReader(str(d / "candump.log")))
    logged = list(can.CanutilsLogReader(str(d / "run" / "can.log")))
    assert len(dumped) > 10_000 and [(m.arbitration_id, bytes(m.data)) for m in dumped] == \
        [(m.arbitration_id, bytes(m.data)) for m in logged]
    decoded = [db.decode_message(m.arbitration_id, bytes(m.data)) for m in dumped]
    assert [db.decode_message(m.arbitration_id, bytes(m.data)) for m in logged] == decoded
    # Received frames carry the kernel's receive timestamp, the one candump prints too.
    rx = [(a.timestamp, b.timestamp) for a, b in zip(dumped, logged, strict=False)
          if a.arbitration_id != BRAKE_COMMAND.frame_id]
    assert sum(abs(a - b) < 2e-6 for a, b in rx) > 0.99 * len(rx)


def test_the_real_rig_config_on_can0_sends_nothing_unarmed_nor_in_lockstep(scenarios):
    d = scenarios / "rig"
    for name in ("noarm", "noarm-soak", "armed-lockstep"):
        assert _rc(d / f"{name}.rc") == 2, (d / f"{name}.stderr.txt").read_text()
        assert not (d / name).exists()
    assert "--arm" in (d / "noarm.stderr.txt").read_text() and "--arm" in (d / "noarm-soak.stderr.txt").read_text()
    assert "--clock lockstep is refused" in (d / "armed-lockstep.stderr.txt").read_text()
    assert (d / "noarm.candump.log").read_text() == ""  # a second listener on can0 heard nothing at all
    record_fault("rig", "configs/rig.yaml on a SocketCAN can0: run and soak unarmed, run armed in lockstep",
                 "nothing on the bus (candump), exit 2", "exit 2 each; candump on can0 recorded 0 frames")


def test_the_real_rig_config_armed_in_realtime_talks_on_can0_and_ends_with_the_safe_command(scenarios):
    d = scenarios / "rig"
    assert _rc(d / "armed.rc") in (0, 1), (d / "armed.stderr.txt").read_text()  # a 1 ms loop does not hold here
    dumped = [BRAKE_COMMAND.decode(bytes(m.data)) for m in can.CanutilsLogReader(str(d / "armed.candump.log"))
              if m.arbitration_id == BRAKE_COMMAND.frame_id]
    assert len(dumped) > 10
    assert all(c.request is Request.RELEASE and c.brake_duty == 0 and c.drive_duty == 0 for c in dumped[-5:])
    assert all(c.brake_duty <= 0.7 + 1 / 4095 for c in dumped)
    assert _summary(d / "armed")["bus"].startswith("socketcan can0")


def test_the_rig_settings_on_vcan0_hold_the_clamp_on_both_sides(scenarios):
    d = scenarios / "rig"
    assert _rc(d / "rc") == 0, (d / "stderr.txt").read_text()
    summary = _summary(d / "run")
    assert summary["result"] == "STOPPED" and summary["bus"].startswith("socketcan vcan0")
    duties = [BRAKE_COMMAND.decode(data).brake_duty for data in _commands(d / "run" / "can.log")]
    lsb = 1 / 4095  # BrakeDuty's 12-bit step: 0.7 is sent as 2867 / 4095
    assert max(duties) == pytest.approx(0.7, abs=lsb) and all(0.0 <= u <= 0.7 + lsb for u in duties)
    truth = read_csv(d / "emulator" / "truth.csv")
    assert max(truth["brake_duty"]) <= 0.7 + lsb  # and the firmware applied no more
    # the braking run on vcan0 ran the C firmware core, the code a rig runs
    assert json.loads((d / "emulator" / "emulator.json").read_text())["firmware"] == "c"
    config = (d / "run" / "config.yaml").read_text()
    assert "overspeed_kmh: 80.0" in config and "duty_clamp: 0.7" in config
    assert max(truth["road_speed_mps"]) * 3.6 < 80.0  # the run never came near the controller's overspeed limit


def test_a_send_error_mid_brake_puts_the_safe_command_on_the_bus_and_the_rig_takes_it(scenarios):
    d = scenarios / "send-error"
    assert _rc(d / "rc") == 1, (d / "stderr.txt").read_text()
    summary = _summary(d / "run")
    assert summary["fault"]["kind"] == "internal" and summary["safe_stop"]["safe_commands_sent"] == 5
    dumped = [bytes(m.data) for m in can.CanutilsLogReader(str(d / "candump.log"))
              if m.arbitration_id == BRAKE_COMMAND.frame_id]
    decoded = [BRAKE_COMMAND.decode(data) for data in dumped]
    last_brake = max(i for i, c in enumerate(decoded) if c.request is Request.BRAKE)
    after = decoded[last_brake + 1:]
    assert len(after) == 5 and all(c.request is Request.RELEASE and c.brake_duty == 0 for c in after)
    assert all(BRAKE_COMMAND.crc_ok(data) for data in dumped[last_brake + 1:])
    # The emulator, which judges CRC, E2E counter and cycle counter as the firmware does, took them.
    emulator = json.loads((d / "emulator" / "emulator.json").read_text())
    assert emulator["final_state"] == "IDLE"
    states = list(read_csv(d / "emulator" / "truth.csv")["state"])
    assert "SAFE" not in states
    record_fault("loop", "send raises mid-brake, on a SocketCAN vcan0 (lockstep)", "the safe command reaches the "
                 "bus and the rig takes it", f"candump: {len(after)} RELEASE after the last BRAKE, valid CRCs; the "
                 "emulator went IDLE, never SAFE", order=13)


def test_can_utils_traffic_is_counted_and_rejected_and_changes_no_command(scenarios):
    d = scenarios / "traffic"
    assert _rc(d / "rc") == 0, (d / "stderr.txt").read_text()
    summary = _summary(d / "run")
    assert summary["result"] == "STOPPED"
    injected = int((d / "injected_each").read_text())
    log = list(can.CanutilsLogReader(str(d / "run" / "can.log")))
    corrupted = [m for m in log if m.arbitration_id == WHEEL_ENCODERS.frame_id
                 and bytes(m.data).hex() == "deadbeef00c0ffee"]
    foreign = [m for m in log if m.is_extended_id or m.arbitration_id not in CONTRACT_IDS]
    assert len(corrupted) == injected and sum(m.arbitration_id == FOREIGN_ID for m in foreign) == injected
    frames = summary["frames"]
    assert frames["wheel_encoders"]["WRONG_CRC"] == injected        # every corrupted reply rejected, counted
    assert frames["foreign_frames"] == len(foreign) > 1000          # every foreign frame counted, none used
    assert _commands(d / "run" / "can.log") == _commands(scenarios / "vcan0" / "run" / "can.log")


def test_two_emulators_on_vcan0_and_vcan1_do_not_see_each_other(scenarios):
    d = scenarios / "vcan0"
    assert _rc(d / "vcan1-emulator.rc") == 0
    on_vcan1 = json.loads((d / "vcan1-emulator" / "emulator.json").read_text())
    assert on_vcan1["frames_read"] == 0 and on_vcan1["replies"] == 0 and on_vcan1["ticks"] > 1000
    vcan1_ids = {m.arbitration_id for m in can.CanutilsLogReader(str(d / "vcan1.candump.log"))}
    assert BRAKE_COMMAND.frame_id not in vcan1_ids and WHEEL_ENCODERS.frame_id not in vcan1_ids
    rejected = sum(n for stream in ("rig_status", "rig_timing", "rig_thresholds")
                   for status, n in _summary(d / "run")["frames"][stream].items() if status not in ("OK",))
    assert rejected == 0  # one RigStatus stream on vcan0: the other emulator's never arrived


def test_socketcan_nodes_get_only_the_frames_they_asked_for_and_never_their_own(scenarios):
    emulator = json.loads((scenarios / "traffic" / "run" / "emulator.json").read_text())
    commands = sum(emulator["brake_command_rx"].values())
    assert emulator["frames_read"] == commands and emulator["other_frames"] == 0  # the flood stayed in the kernel
    log = list(can.CanutilsLogReader(str(scenarios / "traffic" / "run" / "can.log")))
    rx_commands = [m for m in log if m.arbitration_id == BRAKE_COMMAND.frame_id and m.is_rx]
    assert rx_commands == []  # the loop never read its own commands back


def test_a_short_realtime_run_starts_talks_and_stops_cleanly(scenarios):
    d = scenarios / "realtime"
    summary = _summary(d / "run")
    assert _rc(d / "rc") in (0, 1), (d / "stderr.txt").read_text()
    frames = summary["frames"]
    emulator = json.loads((d / "run" / "emulator.json").read_text())
    # It talked: its commands went out over vcan0 and the emulator took and answered them.
    # Whether the loop read the answers in time is not this test's point: in one CI run it
    # overran from the start and read none before its overrun limit ended the run in order.
    assert _commands(d / "run" / "can.log")
    assert emulator["brake_command_rx"]["OK"] > 0 and emulator["replies"] > 0
    assert (d / "left_running").read_text().strip() == ""
    print(f"realtime in the guest: {summary['result'][:80]}; {summary['cycles']} cycles, "
          f"{summary['missed_cycles']} missed, {frames['wheel_encoders']['OK']} replies in time, "
          f"round trip p50 {summary['timing_us']['round_trip']['p50']} us")


def _guests() -> set[int]:
    found = set()
    for proc in os.listdir("/proc"):
        if proc.isdigit():
            try:
                with open(f"/proc/{proc}/cmdline", "rb") as fh:
                    if b"UMLJOB=" in fh.read():
                        found.add(int(proc))
            except OSError:
                pass
    return found


@pytest.mark.parametrize("how", ["ctrl-c", "timeout"])
def test_the_launcher_leaves_nothing_running_after_ctrl_c_or_its_timeout(how):
    if _where() != "uml":
        pytest.skip("the host has its own vcan interfaces: no guest to launch")
    before = _guests()
    args = ["-t", "3"] if how == "timeout" else []
    # A terminal's foreground job: SIGINT at its default. Where the suite itself was started
    # in the background it is ignored, and a shell cannot trap a signal ignored on entry.
    proc = subprocess.Popen([str(SOCKETCAN / "run-in-uml.sh"), *args, "sleep", "60"], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    if how == "ctrl-c":
        time.sleep(2.5)  # booted, the job running
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole foreground group
    proc.wait(timeout=60)  # the launcher, not its output: a guest left running would still hold that
    time.sleep(0.5)
    assert _guests() <= before, "a guest is still running"
    out = proc.stdout.read()
    assert proc.returncode == 125, out
