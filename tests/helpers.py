"""What the tests share: the project's CLIs as a user runs them, a rig-sim process and a
minimal client on a port of each test's own on the host-local bus, the fault
table's records, and the count of runs a machine stall ended."""

import datetime
import json
import os
import platform
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can

from firmware_protocol.bus import BusConfig, open_bus
from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS, RIG_THRESHOLDS, WHEEL_ENCODERS, E2ESender
from firmware_protocol.contract import CYCLE_COUNTER_MODULO
from firmware_protocol.frames import BrakeCommand, Request
from firmware_protocol.process import start_ready

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def run_cli(name: str, *args: str, cwd: Path = ROOT, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run one of the project's console scripts as a user would."""
    return subprocess.run([str(BIN / name), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


# Each test process its own block of ports: xdist's workers (gw0, gw1) run side by side, and
# a worker takes a port for nearly every test it runs, so their blocks must not meet.
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")
_WORKER_INDEX = int(_WORKER[2:]) + 1 if _WORKER.startswith("gw") and _WORKER[2:].isdigit() else 0
_next_port = [40000 + _WORKER_INDEX * 5000 + (os.getpid() % 10) * 400]


def free_port() -> int:
    """A port of this test's own on the host-local bus: buses differ by port."""
    _next_port[0] += 1
    return _next_port[0]


def hil_config(tmp_path: Path, port: int | None = None, **changes: object) -> Path:
    """configs/hil.yaml on a port of the test's own, with keys changed through
    YAML as in yaml_config: `emulator__start=False` sets emulator.start."""
    return yaml_config(tmp_path, "configs/hil.yaml", "hil.yaml", bus__port=port or free_port(), **changes)


def yaml_config(tmp_path: Path, base: str = "configs/hil.yaml", name: str = "config.yaml",
                **changes: object) -> Path:
    """A copy of a shipped config with keys changed through YAML: `bus__channel="can0"` sets
    bus.channel. A config on the host-local bus gets a port of the test's own."""
    import yaml
    data = yaml.safe_load((ROOT / base).read_text())
    # Host-local: udp_multicast keeps hop_limit 0 (the file's, or BusConfig's default; it refuses any other).
    if data.get("bus", {}).get("interface", "udp_multicast") == "udp_multicast":
        data.setdefault("bus", {})["port"] = free_port()
    for dotted, value in changes.items():
        *parents, key = dotted.split("__")
        node = data
        for part in parents:
            node = node.setdefault(part, {})
        node[key] = value
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


# One lockstep identification per plant for a whole test run, every xdist worker included: the
# first test that asks makes it (under a lock), the others read it. make test's first part
# (or a whole run) starts without any (tests/conftest.py).
IDENTIFICATIONS = ROOT / "test-output" / "identifications"
MOVED_RIG = ROOT / "tests" / "data" / "moved_rig.yaml"
IDENTIFIED_PLANTS = {"maker": None, "moved": MOVED_RIG}  # the emulator's default plant, and one the fit does not know


def shared_identification(plant: str) -> tuple[subprocess.CompletedProcess, Path]:
    """`abs-hil identify --clock lockstep` of every experiment against the emulator running
    `plant` (IDENTIFIED_PLANTS): what it printed and exited with, and its folder."""
    import fcntl
    IDENTIFICATIONS.mkdir(parents=True, exist_ok=True)
    out, said = IDENTIFICATIONS / plant, IDENTIFICATIONS / f"{plant}.json"
    with open(IDENTIFICATIONS / f"{plant}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not said.exists():
            work = IDENTIFICATIONS / f"{plant}-config"
            sets = []
            if IDENTIFIED_PLANTS[plant] is not None:
                emulator = yaml_config(work, "configs/emulator.yaml", "emulator.yaml",
                                       rig__params=str(IDENTIFIED_PLANTS[plant]))
                sets = ["--set", f"emulator.config={emulator}"]
            result = run_cli("abs-hil", "identify", "--config", str(hil_config(work)), *sets, "--clock", "lockstep",
                             "--rerun", "off", "--quiet", "--out", str(out), timeout=600)
            said.write_text(json.dumps({"returncode": result.returncode, "stdout": result.stdout,
                                        "stderr": result.stderr}))
    done = json.loads(said.read_text())
    return subprocess.CompletedProcess(["abs-hil", "identify"], done["returncode"], done["stdout"], done["stderr"]), out


def skip_unless_interface_absent(name: str) -> None:
    """A test outside the SocketCAN guest passes --arm only after this: on a lab PC the rig
    may be on can0. It skips, before anything starts, when the interface exists here."""
    import pytest
    if os.path.exists(f"/sys/class/net/{name}"):
        pytest.skip(f"this machine has a network interface {name} (a real rig may be on it): "
                    "this test passes --arm only where it is absent")


class RigSimProcess:
    """A real rig-sim process on its own port, started and stopped by a test."""

    def __init__(self, *args: str, port: int | None = None, out: Path | None = None):
        self.port = port or free_port()
        self.out = out
        cmd = [str(BIN / "rig-sim"), "--port", str(self.port), *args]
        if out is not None:
            cmd += ["--out", str(out)]
        self.proc = start_ready(cmd, cwd=ROOT)

    def stop(self, sig=signal.SIGTERM, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


FAULT_RESULTS = ROOT / "test-output" / "fault_matrix.json"
FAULT_PARTS = ROOT / "test-output" / "fault_matrix.parts"  # each part's session record and its workers' rows


def part_file(part: str, worker: str | None = None) -> Path:
    """A part's session record (part: its -m expression, or "all"), or with `worker` that
    worker's rows ("*" for a glob of them)."""
    slug = part.replace(" ", "_")
    return FAULT_PARTS / (f"{slug}.json" if worker is None else f"{slug}.rows-{worker}.json")


def merge_fault_parts(make_test_parts: tuple[str, str]) -> dict:
    """test-output/fault_matrix.json from the parts' records: a whole run's (one session that
    ran everything, or make test's two parts on the same commit), else the latest part's,
    marked not whole."""
    records = {}
    for f in sorted(FAULT_PARTS.glob("*.json"), key=lambda f: f.stat().st_mtime):
        if ".rows-" not in f.name:
            record = json.loads(f.read_text())
            records[record["_session"]["part"]] = record
    if not records:
        return {"_run": run_facts()}
    whole = records.get("all")
    pair = [records[p] for p in make_test_parts if p in records]
    if whole is not None:
        chosen = [whole]
    elif len(pair) == 2:
        chosen = pair
    else:
        chosen = [list(records.values())[-1]]
    merged: dict = {}
    for record in chosen:
        merged.update({k: v for k, v in record.items() if not k.startswith("_")})
    sessions = [r["_session"] for r in chosen]
    same_run = len({r["_run"]["commit"] for r in chosen}) == 1
    merged["_run"] = chosen[-1]["_run"]
    merged["_session"] = {
        "parts": [s["part"] for s in sessions],
        "exit_status": max(s["exit_status"] for s in sessions),
        "failed": sorted({t for s in sessions for t in s["failed"]}),
        "collected": sum(s["collected"] for s in sessions),
        "whole_suite": same_run and all(s["unselected"] for s in sessions) and (
            whole is not None or len(pair) == 2),
        "excused_runs": [line for s in sessions for line in s["excused_runs"]],
        "skipped_for_the_floor": [t for s in sessions for t in s.get("skipped_for_the_floor", [])],
    }
    return merged
FAULT_GROUPS = ("loss", "delay", "stall", "duplicate", "corrupt", "kill", "loop", "signal", "bus", "traffic", "input",
                "rig", "config")
FAULT_TABLE = ROOT / "docs" / "fault-matrix.md"
_TABLE_HEAD = ("| group | fault | expected | measured in this run | test |", "|---|---|---|---|---|")
_TABLE_COLUMNS = ("group", "case", "expected", "measured", "test")
_TABLE_INTRO = ("# The fault matrix, measured\n\n"
                "Written by `make fault-table` from the figures of one `make test` run: {machine}, {date}, "
                "commit {commit}.\nEach row is a test that passed, and says only what it asserted; "
                "[safety.md](safety.md) says how to read them.\n")


def run_facts() -> dict:
    """The machine, date and commit of this test run, for the fault table."""
    try:
        commit = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=7"], cwd=ROOT, text=True,
                                capture_output=True, timeout=10).stdout.strip() or "unknown"
    except OSError:
        commit = "unknown"
    machine = (f"{os.cpu_count()}-core {platform.machine()} {platform.system()} {platform.release()}, "
               f"Python {platform.python_version()}")
    return {"machine": machine, "date": datetime.date.today().isoformat(), "commit": commit}


_EXCUSED_HEAD = "Runs this test run excused as ended by the machine, each run again once:"


def render_fault_table(facts: dict, rows: list[dict], excused: list[str]) -> str:
    """docs/fault-matrix.md from the run's facts, its rows in table order, and the runs it
    excused as the machine's, with their evidence."""
    lines = [_TABLE_INTRO.format(**facts), *_TABLE_HEAD]
    lines += ["| " + " | ".join(r[c] for c in _TABLE_COLUMNS) + " |" for r in rows]
    lines += ["", _EXCUSED_HEAD, *(f"- {e}" for e in excused)] if excused else ["", _EXCUSED_HEAD + " none."]
    return "\n".join(lines) + "\n"


def table_rows(results: dict) -> list[dict]:
    """The recorded rows (test-output/fault_matrix.json) in table order: by group, then order, then case."""
    rows = [r for key, r in results.items() if not key.startswith("_")]
    return sorted(rows, key=lambda r: (FAULT_GROUPS.index(r["group"]), r["figures"].get("order", 0), r["case"]))


def parse_fault_table(text: str) -> tuple[dict, list[dict], list[str]]:
    """The facts, rows and excused runs of a fault-matrix.md, read back as render_fault_table
    wrote them."""
    facts = re.search(r"one `make test` run: (?P<machine>.+), (?P<date>\d{4}-\d\d-\d\d), commit (?P<commit>\S+)\.$",
                      text, re.M)
    assert facts, "no line naming the machine, date and commit"
    body, excused_text = text.split(_TABLE_HEAD[1] + "\n", 1)[1].split("\n" + _EXCUSED_HEAD, 1)
    excused = [line[2:] for line in excused_text.splitlines() if line.startswith("- ")]
    rows = []
    for line in body.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        assert line.startswith("| ") and line.endswith(" |") and len(cells) == len(_TABLE_COLUMNS), line
        rows.append(dict(zip(_TABLE_COLUMNS, cells, strict=False)))
    return facts.groupdict(), rows, excused


# Rows recorded by a test that has not passed yet, by its node id: conftest writes them to
# FAULT_RESULTS once the test has passed, and drops them if it did not. So a row is called
# where its figures are known, and still only a passed test's row reaches the table.
PENDING_ROWS: dict[str, list[dict]] = {}


def current_test() -> str:
    """The node id of the test running (pytest sets PYTEST_CURRENT_TEST: 'nodeid (phase)')."""
    return os.environ["PYTEST_CURRENT_TEST"].rsplit(" ", 1)[0]


def record_fault(group: str, case: str, expected: str, measured: str, **figures) -> None:
    """One row of docs/fault-matrix.md (`make fault-table` writes it), kept for when this test
    has passed: each row says only what the test's asserts checked."""
    assert group in FAULT_GROUPS, group
    PENDING_ROWS.setdefault(current_test(), []).append(
        {"group": group, "case": case, "expected": expected, "measured": measured, "figures": figures})


def settle_rows(report, results: Path = FAULT_RESULTS) -> None:
    """pytest's report of a test phase: once its call has passed, the test's rows go into this
    run's `results`, each with its test's name; a failed or skipped test's are dropped."""
    if report.when == "call" and report.passed:
        rows = PENDING_ROWS.pop(report.nodeid, [])
        if not rows:
            return
        data = json.loads(results.read_text()) if results.exists() else {}
        test = report.nodeid.removeprefix("tests/")
        for row in rows:
            data[f"{row['group']}: {row['case']}"] = {**row, "test": f"`{test}`"}
        results.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    elif report.failed or (report.when == "call" and report.skipped):
        PENDING_ROWS.pop(report.nodeid, None)


# A run ended by the machine, not the product, only on evidence (summary.json's
# machine_stall): its fault is one a stall can cause, and a stall at least as long as that
# fault's give-up window lay in the window before it, seen by the loop itself (held off
# its CPU) or by one of the machine's witnesses (tests/stall_witness.py, one FIFO-99 process
# per CPU). Never for OVERRUN, nor for a firmware SAFE its watchdog did not cause. Each such
# run is run again once and listed with its evidence, in the test output and in
# docs/fault-matrix.md; more than one in a suite fails the suite (pytest_sessionfinish).
EXCUSED_RUNS: list[str] = []
FIRMWARE_NAME = {"c": "C firmware", "python": "Python firmware"}  # in the fault matrix's rows
MAX_EXCUSED_RUNS = 1
# Runs excused by the floor measured right after them (helpers.slow_floor_after), shown with
# the others; more than MAX_FLOOR_EXCUSED_RUNS fail the suite: a slow spell of a quarter of a
# minute took three runs in a row on 2026-12-25 (a fresh clone of f405168, AMD EPYC), while a
# product that fails on a fast machine fails whatever the floor says.
FLOOR_EXCUSED_RUNS: list[str] = []
MAX_FLOOR_EXCUSED_RUNS = 4
WITNESS_DIR = ROOT / "test-output" / "stall-witness"
WITNESS_SLACK_S = 0.005  # the witness's 2 ms period and both records' 1 ms rounding


def fifo_allowed(priority: int) -> bool:
    """SCHED_FIFO at `priority` is permitted to this user (root, or an rtprio limit)."""
    import resource
    return os.geteuid() == 0 or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= priority


def start_witnesses() -> list[subprocess.Popen]:
    """One stall witness per CPU (SCHED_FIFO 99); none where that is not permitted."""
    WITNESS_DIR.mkdir(parents=True, exist_ok=True)
    for old in WITNESS_DIR.glob("cpu*.txt"):
        old.unlink()
    procs = [subprocess.Popen([sys.executable, str(ROOT / "tests/stall_witness.py"), str(cpu),
                               str(WITNESS_DIR / f"cpu{cpu}.txt")], stderr=subprocess.DEVNULL)
             for cpu in sorted(os.sched_getaffinity(0))]
    time.sleep(0.3)
    return [p for p in procs if p.poll() is None]


def witnessed_stall(window: tuple[float, float], at_least_ms: float, directory: Path = WITNESS_DIR) -> str | None:
    """The longest stall of at least `at_least_ms` that a witness saw overlapping `window`
    (wall-clock start and end: a fault's give-up window), as words; None if none did. A stall
    longer than the window cannot lie inside it, and the wall clock that dates both can jump
    when the whole VM stops: so a long enough stall that overlaps the window counts."""
    start, end = window
    seen = []
    for path in directory.glob("cpu*.txt"):
        for line in path.read_text().splitlines():
            woke, late_ms, cpu = line.split()
            woke, late_ms = float(woke), float(late_ms)
            if (late_ms >= at_least_ms and woke - late_ms / 1000 <= end + WITNESS_SLACK_S
                    and woke >= start - WITNESS_SLACK_S):
                seen.append((late_ms, cpu))
    if not seen:
        return None
    late_ms, cpu = max(seen)
    return f"the witness on CPU {cpu} was held off it {late_ms:.1f} ms"


def machine_evidence(summary: dict) -> str | None:
    """Why the machine, not the product, ended this run, or None when nothing shows it."""
    stall = summary.get("machine_stall") or {}
    if not stall.get("a_stall_can_cause_it"):
        return None
    give_up = stall["give_up_ms"]
    if stall["loop_held_up_long_enough"]:
        seen = f"the loop itself was held off its CPU {stall['loop_held_up_ms']} ms"
    else:
        seen = witnessed_stall(stall["window_unix_s"], give_up) if stall.get("window_unix_s") else None
        if seen is None:
            return None
    return f"{seen}, in the {give_up:g} ms before the {stall['fault']} fault, its give-up"


def counted_external_stall(what: str, summary: dict) -> bool:
    """True, and listed with its evidence, when the machine is shown to have ended the run."""
    evidence = machine_evidence(summary)
    if evidence is None:
        return False
    EXCUSED_RUNS.append(f"{what}: {summary['result'][:90]}; {evidence}")
    return True


def realtime_run(what: str, start, rerun_if=lambda summary: True):
    """start() -> (completed process, summary dict, ...). Run again once, and count it, only
    when rerun_if(summary) (by default any run) and the first run was ended by a proven
    external stall, or by a fault a slow machine can cause while the bare exchange measured
    right after it is over the floor's limit (tests/floor_gate.py). In the second case the
    run waits for the floor to come back under the limit, and the test is skipped for the
    floor if it does not. Any other outcome is the test's."""
    outcome = start()
    if not rerun_if(outcome[1]):
        return outcome
    if counted_external_stall(what, outcome[1]):
        return start()
    if slow_floor_after(what, outcome[1]):
        return start()
    return outcome


def slow_floor_after(what: str, summary: dict) -> bool:
    """True, and listed with its evidence, when a run ended in a fault that a stall can cause
    and the bare exchange measured at once after it is over the limit; it then returns once
    the floor is back under the limit, or skips the test for the floor."""
    import floor_gate
    import pytest
    from transport_floor import describe
    if not (summary.get("machine_stall") or {}).get("a_stall_can_cause_it"):
        return False
    after = floor_gate.measure_now()
    if not after["below_floor"]:
        return False
    FLOOR_EXCUSED_RUNS.append(f"{what}: {summary['result'][:90]}; right after it the bare exchange's round trip "
                              f"(tests/transport_floor.py) had p99 {after['rtt_p99_us']:.0f} us, over the "
                              f"{after['p99_max_us']:.0f} us limit, {after['missed']} replies after the deadline")
    figures = floor_gate.floor_now(fresh=True)
    if figures[-1]["below_floor"]:
        floor_gate.SKIPS.append(os.environ.get("PYTEST_CURRENT_TEST", what).split(" ")[0])
        pytest.skip(f"a run ended in a slow spell and the floor stayed over the limit, {len(figures) + 1} measurements "
                    f"in a row; the best: {describe(min(figures, key=lambda f: f['rtt_p99_us']))}")
    return True


def rig_ended_safe(run_dir: Path) -> str:
    """Asserts that the rig, as the emulator recorded it (truth.csv), ended with drive and
    brake off and its firmware out of every active state; says how it got there."""
    from abs_hil.records.trace import read_csv
    truth = read_csv(run_dir / "truth.csv")
    last = str(truth["state"][-1])
    assert last in ("IDLE", "SAFE", "STOPPED"), f"the rig ended in {last}"
    assert truth["brake_duty"][-1] == 0.0 and truth["drive_duty"][-1] == 0.0, "the rig ended with an output on"
    return {"IDLE": "the rig took the RELEASE (IDLE)", "SAFE": "the rig went SAFE by its watchdog, the RELEASE lost",
            "STOPPED": "the rig STOPPED"}[last]


def telemetry_lost_nothing(run_dir: Path) -> None:
    """Asserts that the run's logger wrote every trace row and frame the loop handed it."""
    telemetry = json.loads((run_dir / "telemetry.json").read_text())
    assert telemetry["trace_rows_lost"] == 0 and telemetry["frames_lost"] == 0, telemetry


REPLY_IDS = {WHEEL_ENCODERS.frame_id, RIG_STATUS.frame_id, RIG_THRESHOLDS.frame_id}


class Client:
    """A minimal controller for tests: sends commands, collects the rig's frames."""

    def __init__(self, port, channel=BusConfig.channel):
        self.bus = open_bus(BusConfig(channel=channel, port=port))
        self.sender = E2ESender(BRAKE_COMMAND)
        self.cycle = 0
        self.frames = []   # (host time, id, bytes) of everything the rig sent

    def send(self, request, brake=0.0, drive=0.0):
        data = self.sender.encode(BrakeCommand(request, self.cycle % CYCLE_COUNTER_MODULO, brake, drive))
        self.bus.send(can.Message(arbitration_id=BRAKE_COMMAND.frame_id, data=data, is_extended_id=False))
        self.cycle += 1
        return time.monotonic()

    def drain(self, until):
        while True:
            msg = self.bus.recv(max(until - time.monotonic(), 0.0))
            if msg is None:
                return
            if msg.arbitration_id in REPLY_IDS:
                self.frames.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))

    def wait_reply(self, timeout=1.0):
        """Lockstep: wait for the reply to the last command; False if none came (a lost frame)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.bus.recv(end - time.monotonic())
            if msg is not None and msg.arbitration_id in REPLY_IDS:
                self.frames.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))
                if msg.arbitration_id == WHEEL_ENCODERS.frame_id:
                    return True
        return False

    def states(self):
        return [(t, RIG_STATUS.decode(d).state) for t, i, d in self.frames if i == RIG_STATUS.frame_id]

    def close(self):
        self.bus.shutdown()


def summarizes_as_it_ran(run_dir: Path) -> None:
    """`abs-hil summarize DIR` gives, from the folder alone, the summary.json the run wrote."""
    result = run_cli("abs-hil", "summarize", str(run_dir), "--check")
    assert result.returncode == 0 and result.stdout.strip().endswith(": the same"), result.stdout + result.stderr


def lockstep_run(args=(), reply_timeout=1.0):
    """A fixed command sequence against a lockstep rig; every frame the rig sent, in order."""
    with RigSimProcess("--clock", "lockstep", *args) as rig:
        client = Client(rig.port)
        try:
            for k in range(1500):
                if k < 1200:
                    client.send(Request.SPIN_UP, drive=1.0)
                else:
                    client.send(Request.BRAKE, brake=0.55)
                assert client.wait_reply(reply_timeout) or args, "no reply from rig-sim"
        finally:
            client.close()
        assert rig.stop() == 0
    return [(i, d) for _, i, d in client.frames]


def held(config, role: str) -> bool:
    """Whether someone holds `role`'s lock of the bus (firmware_protocol/bus_lock.py), read
    from the kernel's /proc/locks without taking it: a probe that took the lock for a moment
    once refused the very emulator it waited for ("a process that has not said", CI of
    stop 42)."""
    from firmware_protocol.bus_lock import lock_path
    try:
        st = os.stat(lock_path(config, role))
    except FileNotFoundError:
        return False
    inode = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    # "1: FLOCK  ADVISORY  WRITE pid maj:min:inode 0 EOF"; a waiter's line has "->" second
    rows = (line.split() for line in Path("/proc/locks").read_text().splitlines())
    return any(len(row) > 5 and row[1] == "FLOCK" and row[5] == inode for row in rows)


def wait_held(config, role: str, run: subprocess.Popen, timeout_s: float = 20.0) -> None:
    """Until the run's `role` holds the bus; what the run said if it ended first."""
    import pytest
    end = time.monotonic() + timeout_s
    while not held(config, role):
        if run.poll() is not None:
            out, err = run.communicate()
            pytest.fail(f"the run ended (exit {run.returncode}) before its {role} held the bus: "
                        f"{out[-800:]} {err[-1500:]}")
        assert time.monotonic() < end, f"nobody took the {role} lock of {config.describe()}"
        time.sleep(0.02)
