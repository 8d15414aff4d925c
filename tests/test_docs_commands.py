"""The commands the docs give are run as written: every line of every ```sh block of
README.md and docs/*.md (an unmarked block is sample output), each block in a folder of its
own, in order, with the project's .venv, configs, examples and tests beside it as in a
clone. A command is run as written unless NOT_RUN says why not (the real rig, the 30-run
bench, the 30-minute soak) or RUN_AS says what runs in its place and why (a short
duration or lockstep where the text allows it, a placeholder filled in); a command that
runs until it is stopped (SERVICES) is started, must come up, and must stop cleanly on
SIGTERM. A quickstart that fails fails here."""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from abs_hil.exitcodes import EXIT_FAULT

from helpers import IDENTIFICATIONS, ROOT, shared_identification

# Every block is slow to run; a block whose commands run a realtime loop, an emulator that is
# talked to (a service left alone for SERVICE_UP_S is not) or a bench is also realtime, and
# runs in make test's part that has the machine to itself. All of them share the host-local
# bus's default address, so under xdist they run one after another, on one worker (the group
# "docs").
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("docs")]

DOCS = (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")))
LINKED = (".venv", "configs", "examples", "tests", "Makefile", "pyproject.toml")  # a clone's, beside each block

MOVED_RIG = "tests/data/moved_rig.yaml"
NOT_RUN = {
    "make run": "its set-up is make test's own; what it runs is `abs-hil run`, the next block's first line",
    "make test": "the suite itself",
    "make bench": "the 30-run bench (its --runs 2 form runs below)",
    ".venv/bin/abs-hil run --config configs/rig.yaml --arm": "--arm: the real rig on can0",
    ".venv/bin/abs-hil run --config configs/vcan0.yaml": "SocketCAN vcan0, which this kernel lacks; "
                                                         "tests/test_socketcan.py runs it in the guest",
    ".venv/bin/abs-hil identify --config configs/rig.yaml --arm --out runs/id": "--arm: the real rig on can0",
    ".venv/bin/abs-hil soak --minutes 30": "the 30-minute soak (its lockstep form runs below)",
    ".venv/bin/abs-hil soak --minutes 30 --config configs/rig.yaml --arm": "--arm: the real rig on can0",
    ".venv/bin/abs-hil campaign FILE --cluster tcp://10.0.0.5:8786": "an example address of a Dask scheduler",
    ".venv/bin/abs-hil compare --cluster tcp://10.0.0.5:8786": "an example address of a Dask scheduler",
    ".venv/bin/rig-sim --interface socketcan --channel vcan0": "SocketCAN vcan0, which this kernel lacks; "
                                                              "tests/test_socketcan.py runs rig-sim there",
    "canplayer -I DIR/can.log vcan0=can0": "SocketCAN vcan0, which this kernel lacks; tests/test_socketcan.py "
                                           "replays a run with canplayer there",
    "make c-code": "it rewrites the clone's firmware_protocol/c/; tests/test_protocol_c.py checks that what is "
                   "committed is what it generates",
}
RUN_AS = {  # (what runs instead, why)
    ".venv/bin/abs-hil bench --runs 10 --hog": (".venv/bin/abs-hil bench --runs 1 --hog --floor-cycles 3000",
                                                "1 run and a 3 s cyclictest floor, not 10 and 30 s"),
    ".venv/bin/abs-hil bench --runs 10 --fifo 0": (".venv/bin/abs-hil bench --runs 1 --fifo 0 --floor-cycles 3000",
                                                   "1 run and a 3 s cyclictest floor, not 10 and 30 s"),
    ".venv/bin/abs-hil bench --runs 30": (".venv/bin/abs-hil bench --runs 2 --floor-cycles 3000",
                                          "2 runs and a 3 s cyclictest floor: make bench has the 30"),
    ".venv/bin/abs-hil soak --minutes 3 --clock lockstep": (".venv/bin/abs-hil soak --minutes 0.5 --clock lockstep",
                                                            "half a minute of it, not 3"),
    ".venv/bin/abs-hil identify --out runs/id": (
        f"cp -r {IDENTIFICATIONS / 'maker'} runs/id",
        "the suite's one identification of the maker plant (tests/helpers.py shared_identification: this "
        "command with --clock lockstep, as the line's comment offers, on a port of its own), copied"),
    ".venv/bin/abs-hil campaign configs/campaigns/retune_on_plant.yaml --set emulator.rig.params=my_rig.yaml": (
        f".venv/bin/abs-hil campaign configs/campaigns/retune_on_plant.yaml --set emulator.rig.params={MOVED_RIG}",
        "a fitted plant's file of the tests' own: this block has no identification of its own"),
    ".venv/bin/abs-hil campaign configs/campaigns/gain_sweep.yaml --out DIR": (
        ".venv/bin/abs-hil campaign configs/campaigns/gain_sweep.yaml --out runs/sweep", "DIR filled in"),
    ".venv/bin/abs-hil campaign --report DIR": (".venv/bin/abs-hil campaign --report runs/sweep",
                                                "DIR: the sweep's folder above"),
    "log2asc -I DIR/can.log can0 > run.asc": ("log2asc -I runs/one/can.log -O run.asc can0",
                                              "DIR: a run of this block's own (runs/one); -O for the redirection"),
    ".venv/bin/python -m can.logconvert DIR/can.log run.blf": (
        ".venv/bin/python -m can.logconvert runs/one/can.log run.blf", "DIR: a run of this block's own"),
    ".venv/bin/abs-hil simulate --config configs/paper_sim.yaml --controller nffc+pd --out DIR": (
        ".venv/bin/abs-hil simulate --config configs/paper_sim.yaml --controller nffc+pd --out runs/nffc",
        "DIR filled in"),
    ".venv/bin/abs-hil simulate --config configs/paper_sim.yaml --controller pd --out DIR": (
        ".venv/bin/abs-hil simulate --config configs/paper_sim.yaml --controller pd --out runs/pd", "DIR filled in"),
    ".venv/bin/abs-hil simulate --config configs/rig_sim.yaml --out DIR": (
        ".venv/bin/abs-hil simulate --config configs/rig_sim.yaml --out runs/rig", "DIR filled in"),
}
# The benches that load the machine on purpose (a CPU hog; the loop at normal priority) measure
# how often a run still stops there. A run that faults instead is their finding, not an error in
# the doc: exit 1 is then the bench's documented answer (abs_hil/exitcodes.py), every run
# accounted for in its bench.json and each one ended with the safe command.
STRESS_BENCHES = {RUN_AS[f".venv/bin/abs-hil bench --runs 10 {flag}"][0] for flag in ("--hog", "--fifo 0")}
# Blocks that need a run folder of their own first (runs/one): the first line of the block
# they begin with, and how it is made.
PREPARE = {"canplayer -I DIR/can.log vcan0=can0": ".venv/bin/abs-hil run --clock lockstep --rerun off --out runs/one"}
# Commands that run until stopped (Ctrl-C, SIGTERM): started, up after SERVICE_UP_S, then
# stopped by SIGTERM, which must end them cleanly, before the next line. A line that ends in
# " &" is started the same way and left running for the rest of its block.
SERVICES = {".venv/bin/rig-sim --config configs/emulator.yaml", ".venv/bin/rig-sim --clock lockstep --out runs/emu",
            ".venv/bin/rig-sim --channel 239.74.163.3", ".venv/bin/rig-sim --set rig.params=manual --set "
            "faults.drop_rx=0.02", ".venv/bin/rig-sim --firmware python --clock lockstep --out runs/emu-py"}
SERVICE_UP_S = 3.0       # a service still running after this long is up (rig-sim exits at once on a bad start)
TIMEOUT_S = 1800         # any one command (the identification's fit is the longest)


@dataclass(frozen=True)
class Block:
    doc: str
    line: int
    commands: tuple[str, ...]   # as written, comments removed

    @property
    def id(self) -> str:
        return f"{self.doc}:{self.line}"


def _without_comment(line: str) -> str:
    return re.sub(r"\s+#\s.*$", "", line).strip()


def blocks() -> list[Block]:
    found = []
    for doc in DOCS:
        lines = doc.read_text().splitlines()
        start = None
        for n, line in enumerate(lines, start=1):
            if start is None and line.strip() == "```sh":
                start, commands = n, []
            elif start is not None and line.strip() == "```":
                found.append(Block(str(doc.relative_to(ROOT)), start, tuple(commands)))
                start = None
            elif start is not None and line.strip() and not line.lstrip().startswith("#"):
                commands.append(_without_comment(line))
    return found


BLOCKS = blocks()
# What runs against the wall clock unless it says --clock lockstep: the loop, the emulator, the benches.
REALTIME_PREFIXES = ("abs-hil run", "abs-hil bench", "abs-hil soak", "abs-hil identify", "abs-hil show", "make bench",
                     "make run", "rig-sim")
OFFLINE_PREFIXES = ("rig-sim fit", "rig-sim roads", "rig-sim open-loop")


def runs_in_realtime(written: str) -> bool:
    """Whether the command as it runs here (RUN_AS applied) keeps time against the wall clock.
    A service is not: nothing talks to it in its SERVICE_UP_S, and nothing of it is timed."""
    if written in NOT_RUN or written in SERVICES:
        return False
    command = RUN_AS.get(written, (written, ""))[0].removeprefix(".venv/bin/")
    return ("--clock lockstep" not in command and command.startswith(REALTIME_PREFIXES)
            and not command.startswith(OFFLINE_PREFIXES))


def block_params() -> list:
    return [pytest.param(b, id=b.id, marks=[pytest.mark.realtime] if any(map(runs_in_realtime, b.commands)) else [])
            for b in BLOCKS]


def test_the_docs_have_command_blocks_and_every_exception_is_still_in_them():
    written = {c for b in BLOCKS for c in b.commands}
    assert len(BLOCKS) >= 10
    stale = sorted((set(NOT_RUN) | set(RUN_AS) | set(PREPARE)) - written)
    assert not stale, f"exceptions for commands no doc gives any more: {stale}"
    assert not set(NOT_RUN) & set(RUN_AS)


@pytest.fixture(scope="module")
def clone(tmp_path_factory):
    return tmp_path_factory.mktemp("docs")


def _workspace(clone: Path, block: Block) -> Path:
    ws = clone / block.id.replace("/", "_").replace(":", "_")
    ws.mkdir()
    for name in LINKED:
        (ws / name).symlink_to(ROOT / name)
    return ws


def _run(command: str, ws: Path) -> subprocess.CompletedProcess:
    if command.startswith("make "):
        command = f"make -C {ROOT} {command[5:]}"
    return subprocess.run(shlex.split(command), cwd=ws, capture_output=True, text=True, timeout=TIMEOUT_S,
                          env={**os.environ, "PATH": f"{ROOT / '.venv' / 'bin'}:{os.environ['PATH']}"})


def _service(command: str, ws: Path) -> subprocess.Popen:
    proc = subprocess.Popen(shlex.split(command), cwd=ws, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(SERVICE_UP_S)
    if proc.poll() is not None:
        out, err = proc.communicate()
        pytest.fail(f"{command}: exited {proc.returncode} instead of running: {err[-1000:]}")
    return proc


def _stop(proc: subprocess.Popen, command: str) -> None:
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, f"{command}: exit {proc.returncode} on SIGTERM: {err[-1000:]}"


@pytest.mark.parametrize("block", block_params())
def test_a_command_block_runs_as_written(block, clone):
    ws = _workspace(clone, block)
    services: list[tuple[subprocess.Popen, str]] = []
    skipped = []
    try:
        if block.commands and block.commands[0] in PREPARE:
            done = _run(PREPARE[block.commands[0]], ws)
            assert done.returncode == 0, done.stderr[-2000:]
        for written in block.commands:
            if written in NOT_RUN:
                skipped.append(f"{written}: {NOT_RUN[written]}")
                continue
            command = RUN_AS.get(written, (written, ""))[0]
            if str(IDENTIFICATIONS) in command:
                made, _ = shared_identification("maker")
                assert made.returncode == 0, made.stderr[-2000:]
                (ws / "runs").mkdir(exist_ok=True)  # where identify would have made it
            if command in SERVICES:
                _stop(_service(command, ws), command)
                continue
            if command.endswith(" &"):
                command = command[:-2]
                services.append((_service(command, ws), command))
                continue
            done = _run(command, ws)
            if command in STRESS_BENCHES and done.returncode == EXIT_FAULT:
                _every_bench_run_ended_safe(ws, command)
                continue
            assert done.returncode == 0, f"{command}: exit {done.returncode}: {done.stderr[-2000:]}"
            check = CHECKS.get(command)
            if check is not None:
                check(ws, done)
        for proc, command in services:
            _stop(proc, command)
        services.clear()
    finally:
        for proc, _ in services:
            proc.kill()
            proc.wait()
    if skipped and len(skipped) == len(block.commands):
        pytest.skip("; ".join(skipped))
    for line in skipped:
        print(f"not run: {line}")


def _every_bench_run_ended_safe(ws: Path, command: str) -> None:
    """A stress bench that exited 1: its report has every run, each STOPPED or ended by a fault
    with the safe command sent, and it says how many stopped."""
    report = json.loads(max((ws / "runs").glob("*-bench/bench.json")).read_text())
    runs = int(re.search(r"--runs (\d+)", command).group(1))
    results = report["results"]
    assert len(results) == runs and report["stopped"] < runs, report
    assert all(r == "STOPPED" or (r.startswith("FAULT") and r.endswith("safe command sent")) for r in results), results
    print(f"{command}: {report['stopped']} of {runs} STOPPED, exit 1 as documented; {results}")


def _fitted_within_tolerance(ws: Path, done: subprocess.CompletedProcess) -> None:
    """The quickstart's fit on the default emulator (the maker set) is within the bench's tolerances."""
    from rig_sim.plant import load_plant
    from sil_harness.fit_score import score
    misses = score(load_plant(str(ws / "my_rig.yaml")), load_plant("maker")).misses()
    assert not misses, misses


CHECKS = {".venv/bin/rig-sim fit runs/id --from maker --out my_rig.yaml": _fitted_within_tolerance}
