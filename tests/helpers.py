"""What the tests share: the project's CLIs as a user runs them, a rig-sim process and a
minimal client on a port of each test's own (the host-local bus, hop_limit 0), the fault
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

from abs_hil.supervisor import STALL_FAULTS
from firmware_protocol.bus import BusConfig, open_bus
from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS, RIG_THRESHOLDS, WHEEL_ENCODERS, E2ESender
from firmware_protocol.contract import CYCLE_COUNTER_MODULO
from firmware_protocol.frames import BrakeCommand
from firmware_protocol.process import start_ready

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def run_cli(name: str, *args: str, cwd: Path = ROOT, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run one of the project's console scripts as a user would."""
    return subprocess.run([str(BIN / name), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


_next_port = [44000 + (os.getpid() % 400) * 20]


def free_port() -> int:
    """A port of this test's own on the host-local bus (hop_limit 0): buses differ by port."""
    _next_port[0] += 1
    return _next_port[0]


def hil_config(tmp_path: Path, port: int | None = None, **changes: str) -> Path:
    """configs/hil.yaml on a port of the test's own (hop_limit 0), with text replacements."""
    text = (ROOT / "configs/hil.yaml").read_text().replace("port: 43113", f"port: {port or free_port()}")
    for old, new in changes.items():
        assert old in text, old
        text = text.replace(old, new)
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "hil.yaml"
    path.write_text(text)
    return path


def yaml_config(tmp_path: Path, base: str = "configs/hil.yaml", name: str = "config.yaml", **changes) -> Path:
    """A copy of a shipped config with keys changed through YAML: `bus__channel="can0"` sets
    bus.channel. A config on the host-local bus gets a port of the test's own (hop_limit 0)."""
    import yaml
    data = yaml.safe_load((ROOT / base).read_text())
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
FAULT_GROUPS = ("loss", "delay", "stall", "duplicate", "corrupt", "kill", "loop", "signal", "bus", "traffic", "input",
                "rig", "config")
FAULT_TABLE = ROOT / "docs" / "fault-matrix.md"
_TABLE_HEAD = ("| group | fault | expected | measured in this run |", "|---|---|---|---|")
_TABLE_INTRO = ("# The fault matrix, measured\n\n"
                "Written by `make fault-table` from the figures of one `make test` run: {machine}, {date}, "
                "commit {commit}.\nEach row is a test; [safety.md](safety.md) says how to read them.\n")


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


def render_fault_table(facts: dict, rows: list[dict]) -> str:
    """docs/fault-matrix.md from the run's facts and its rows, in table order."""
    lines = [_TABLE_INTRO.format(**facts), *_TABLE_HEAD]
    lines += [f"| {r['group']} | {r['case']} | {r['expected']} | {r['measured']} |" for r in rows]
    return "\n".join(lines) + "\n"


def table_rows(results: dict) -> list[dict]:
    """The recorded rows (test-output/fault_matrix.json) in table order: by group, then order, then case."""
    rows = [r for key, r in results.items() if not key.startswith("_")]
    return sorted(rows, key=lambda r: (FAULT_GROUPS.index(r["group"]), r["figures"].get("order", 0), r["case"]))


def parse_fault_table(text: str) -> tuple[dict, list[dict]]:
    """The facts and rows of a fault-matrix.md, read back as render_fault_table wrote them."""
    facts = re.search(r"one `make test` run: (?P<machine>.+), (?P<date>\d{4}-\d\d-\d\d), commit (?P<commit>\S+)\.$",
                      text, re.M)
    assert facts, "no line naming the machine, date and commit"
    body = text.split(_TABLE_HEAD[1] + "\n", 1)[1]
    rows = []
    for line in body.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        assert line.startswith("| ") and line.endswith(" |") and len(cells) == 4, line
        rows.append(dict(zip(("group", "case", "expected", "measured"), cells)))
    return facts.groupdict(), rows


def record_fault(group: str, case: str, expected: str, measured: str, **figures) -> None:
    """One row of docs/fault-matrix.md (`make fault-table` writes it), from this run."""
    assert group in FAULT_GROUPS, group
    FAULT_RESULTS.parent.mkdir(exist_ok=True)
    data = json.loads(FAULT_RESULTS.read_text()) if FAULT_RESULTS.exists() else {}
    data[f"{group}: {case}"] = {"group": group, "case": case, "expected": expected, "measured": measured,
                                "figures": figures}
    FAULT_RESULTS.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


# A run ended by the machine, not the product: a link fault after the loop itself woke more
# than 20 ms late (summary.json 'external_stall'). Each is counted. One that the machine's
# own witnesses saw too (a CPU stopped for 20 ms or more at the same time as the loop's
# worst wake-up, tests/stall_witness.py) is the machine's; of the others, more than one in
# a suite fails the suite (pytest_sessionfinish), so an overloaded product cannot hide.
EXTERNAL_STALLS: list[str] = []
WITNESSED_STALLS: list[str] = []
MAX_EXTERNAL_STALLS = 1
WITNESS_DIR = ROOT / "test-output" / "stall-witness"
WITNESSED_STALL_MS = 20.0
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


def witnessed_stall(stall: tuple[float, float], directory: Path = WITNESS_DIR) -> str | None:
    """The longest stall of WITNESSED_STALL_MS or more that a witness saw overlapping `stall`
    (wall-clock start and end of the loop's own)."""
    start, end = stall
    seen = []
    for path in directory.glob("cpu*.txt"):
        for line in path.read_text().splitlines():
            woke, late_ms, cpu = line.split()
            woke, late_ms = float(woke), float(late_ms)
            if (late_ms >= WITNESSED_STALL_MS and woke - late_ms / 1000 <= end + WITNESS_SLACK_S
                    and woke >= start - WITNESS_SLACK_S):
                seen.append((late_ms, cpu))
    if not seen:
        return None
    late_ms, cpu = max(seen)
    return f"the witness on CPU {cpu} woke {late_ms:.1f} ms late"


def ended_by_external_stall(summary: dict) -> bool:
    fault = summary.get("fault") or {}
    return bool(summary.get("external_stall")) and fault.get("kind") in {k.value for k in STALL_FAULTS}


def counted_external_stall(what: str, summary: dict) -> bool:
    """True, and counted, when `summary` is of a run that a proven external stall ended."""
    if not ended_by_external_stall(summary):
        return False
    late_ms, at = summary["max_wake_lateness_ms"], summary.get("max_wake_lateness_at_unix_s")
    line = f"{what}: {summary['result'][:90]} (the loop woke {late_ms} ms late"
    witness = witnessed_stall((at - late_ms / 1000, at)) if at is not None else None
    (WITNESSED_STALLS if witness else EXTERNAL_STALLS).append(f"{line}; {witness or 'no witness saw it'})")
    return True


def realtime_run(what: str, start, rerun_if=lambda summary: True):
    """start() -> (completed process, summary dict, ...). Run again once, and count it, only
    when the first run was ended by a proven external stall and rerun_if(summary) (by default
    any such run); any other outcome is the test's."""
    outcome = start()
    if rerun_if(outcome[1]) and counted_external_stall(what, outcome[1]):
        outcome = start()
    return outcome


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
