"""Mutation testing of the C firmware core's safety rules (make mutation, after the Python's).

    python tests/c_mutation_score.py [--jobs N]

universalmutator makes the mutants of the functions in SAFETY_FUNCTIONS of
firmware/core/abs_rig_fw.c (the state machine, watchdog, trip, clamp, full brake,
standstill, the checks of every command, the bad-frame counter). A mutant that does not
compile is not counted. Each one is killed by, in turn:
  1. the recorded vectors: VECTOR_STREAMS derandomized hypothesis streams through
     tests/c/replay_vectors.c, whose answers must be the Python core's;
  2. the core's boundary tests (tests/test_safety_rules.py and tests/test_faults_firmware.py,
     their C cases) with the mutant loaded in place of the core (ABS_RIG_FW_LIBRARY).
  0. tests/c/core_edges.c: NULL arguments, limits out of order, a NULL buffer;
(every C program built with -fsanitize=undefined, so that an index past an array is a kill.)
Prints the score apart from the Python one, every survivor with its line, and writes
test-output/c-mutation.json; exit 1 below REQUIRED_SHARE.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import difflib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from rig_sim.firmware_c import INCLUDE_DIRS, LIBRARY_ENV, SOURCES  # noqa: E402

from firmware_streams import record_vectors  # noqa: E402

CORE = ROOT / "firmware/core/abs_rig_fw.c"
SAFETY_FUNCTIONS = ("active", "delta32", "abs_rig_fw_init", "apply_outputs", "standstill_reset", "standstill_update",
                    "enter_full_brake", "enter_safe", "bad_frame", "command", "abs_rig_fw_on_frame", "abs_rig_fw_tick")
VECTOR_STREAMS = 150
REQUIRED_SHARE = 0.90
BOUNDARY_TESTS = ("tests/test_safety_rules.py", "tests/test_faults_firmware.py")
OUT = ROOT / "test-output" / "c-mutation.json"
HARNESSES = (ROOT / "tests/c/replay_vectors.c", ROOT / "tests/c/core_edges.c")
SANITIZE = ("-fsanitize=undefined", "-fno-sanitize-recover=all")


def scope_lines() -> dict[int, str]:
    """Line number -> function, for the bodies of SAFETY_FUNCTIONS."""
    lines = CORE.read_text().splitlines()
    scope, current = {}, None
    for n, line in enumerate(lines, 1):
        m = re.match(r"^(?:static )?\w[\w ]*?\**\b(\w+)\(", line)
        if m and not line.startswith(" "):
            current = m.group(1) if m.group(1) in SAFETY_FUNCTIONS else None
        if current:
            scope[n] = current
        if line == "}":
            current = None
    missing = set(SAFETY_FUNCTIONS) - set(scope.values())
    if missing:
        raise SystemExit(f"c_mutation_score: not found in {CORE.name}: {', '.join(sorted(missing))}")
    return scope


def boundary_tests() -> list[str]:
    """The C cases of the core's boundary tests (not the one that starts rig-sim)."""
    out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
                          *BOUNDARY_TESTS], cwd=ROOT, capture_output=True, text=True).stdout
    return [t for t in out.split() if t.endswith("[c]") and "stale_resets" not in t]


def build_others(tmp: Path) -> tuple[list[str], list[str]]:
    """The sources a mutant links with, compiled once: (objects for the harness, -fPIC ones)."""
    includes = [f"-I{d}" for d in INCLUDE_DIRS]
    plain, pic = [], []
    for src in [*HARNESSES, *(s for s in SOURCES if s != CORE)]:
        for flags, out in ((list(SANITIZE), plain), (["-fPIC"], pic)):
            if src in HARNESSES and "-fPIC" in flags:
                continue
            obj = tmp / f"{src.stem}{'-pic' if '-fPIC' in flags else ''}.o"
            subprocess.run(["gcc", "-std=c11", "-O1", *flags, *includes, "-c", "-o", str(obj), str(src)], check=True)
            out.append(str(obj))
    return plain, pic


def judge(mutant: Path, work: Path, vectors: Path, expected: str, tests: list[str],
          others: tuple[list[str], list[str]]) -> tuple[str, str]:
    """(status, how): killed by vectors or tests, survived, or invalid (does not compile)."""
    includes = [f"-I{d}" for d in INCLUDE_DIRS]
    objects = dict(zip(("replay", "edges"), others[0][:2], strict=True))
    mutant_obj = work / "core.o"
    built = subprocess.run(["gcc", "-std=c11", "-O1", "-w", *SANITIZE, *includes, "-c", "-o", str(mutant_obj),
                            str(mutant)], capture_output=True, text=True)
    if built.returncode:
        return "invalid", "does not compile"
    for name in objects:
        if subprocess.run(["gcc", *SANITIZE, "-o", str(work / name), objects[name], str(mutant_obj), *others[0][2:]],
                          capture_output=True).returncode:
            return "invalid", "does not link"
    try:
        if subprocess.run([str(work / "edges")], capture_output=True, timeout=20).returncode:
            return "killed", "edges"
    except subprocess.TimeoutExpired:
        return "killed", "edges (timeout)"
    exe = work / "replay"
    try:
        ran = subprocess.run([str(exe), str(vectors), str(work / "out.txt")], capture_output=True, timeout=20)
    except subprocess.TimeoutExpired:
        return "killed", "vectors (timeout)"
    if ran.returncode or (work / "out.txt").read_text() != expected:
        return "killed", "vectors"
    lib = work / "core.so"
    built = subprocess.run(["gcc", "-std=c11", "-O1", "-w", "-fPIC", "-shared", *includes, "-o", str(lib), str(mutant),
                            *others[1]], capture_output=True, text=True)
    if built.returncode:
        return "invalid", "does not build as a library"
    try:
        ran = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests], cwd=ROOT,
                             env={**os.environ, LIBRARY_ENV: str(lib)}, capture_output=True, timeout=300)
    except subprocess.TimeoutExpired:
        return "killed", "boundary tests (timeout)"
    return ("killed", "boundary tests") if ran.returncode else ("survived", "")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--limit", type=int, default=None, help="judge only the first N mutants (a quick look)")
    args = parser.parse_args()
    mutate = shutil.which("mutate") or str(Path(sys.executable).with_name("mutate"))
    if not Path(mutate).exists() or shutil.which("gcc") is None:
        print("c_mutation_score: needs universalmutator (pip install -e '.[mutation]') and gcc", file=sys.stderr)
        return 2
    scope = scope_lines()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        (tmp / "lines.txt").write_text("\n".join(map(str, sorted(scope))) + "\n")
        made = subprocess.run([mutate, str(CORE), "c", "--noCheck", "--lines", str(tmp / "lines.txt"), "--mutantDir",
                               str(tmp / "mutants")], cwd=tmp, capture_output=True, text=True)
        mutants = sorted((tmp / "mutants").glob("*.c"), key=lambda p: int(re.findall(r"\d+", p.stem)[-1]))
        if made.returncode or not mutants:
            print(f"c_mutation_score: mutate made no mutants: {made.stderr[-500:]}", file=sys.stderr)
            return 2
        vectors = tmp / "vectors.txt"
        expected = "\n".join(record_vectors(vectors, VECTOR_STREAMS, derandomize=True)) + "\n"
        tests = boundary_tests()
        others = build_others(tmp)
        if not tests:
            print("c_mutation_score: no C boundary tests collected", file=sys.stderr)
            return 2
        original = CORE.read_text().splitlines()
        (tmp / "work" / "original").mkdir(parents=True)
        status, how = judge(CORE, tmp / "work" / "original", vectors, expected, tests, others)
        if status != "survived":  # the unmutated core must pass both, or no mutant's death means anything
            print(f"c_mutation_score: the core itself fails ({status}: {how})", file=sys.stderr)
            return 2
        mutants = mutants[:args.limit] if args.limit else mutants

        def one(mutant: Path) -> dict:
            work = tmp / "work" / mutant.stem
            work.mkdir(parents=True)
            status, how = judge(mutant, work, vectors, expected, tests, others)
            changed = [line for line in difflib.unified_diff(original, mutant.read_text().splitlines(), lineterm="",
                                                             n=0) if line.startswith(("-", "+"))
                       and not line.startswith(("---", "+++"))]
            where = next((int(m.group(1)) for line in difflib.unified_diff(
                original, mutant.read_text().splitlines(), lineterm="", n=0)
                if (m := re.match(r"@@ -(\d+)", line))), 0)
            return {"mutant": mutant.name, "line": where, "function": scope.get(where, "?"), "status": status,
                    "how": how, "change": changed}

        with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
            results = list(pool.map(one, mutants))
    valid = [r for r in results if r["status"] != "invalid"]
    killed = [r for r in valid if r["status"] == "killed"]
    survivors = [r for r in valid if r["status"] == "survived"]
    share = len(killed) / len(valid) if valid else 0.0
    by_function: dict[str, list[int]] = {}
    for r in valid:
        counts = by_function.setdefault(r["function"], [0, 0])
        counts[r["status"] == "killed"] += 1
    for function, (alive, dead) in sorted(by_function.items()):
        print(f"  {function}: {dead} killed, {alive} survived")
    for r in survivors:
        print(f"  survived: line {r['line']} ({r['function']}): {' / '.join(r['change'])}")
    by_how = {h: sum(r["how"] == h for r in killed) for h in sorted({r["how"] for r in killed})}
    print(f"C core mutants in scope: {len(valid)} ({len(results) - len(valid)} did not compile, not counted); "
          f"killed {len(killed)} ({', '.join(f'{n} by {h}' for h, n in by_how.items())}), survived {len(survivors)}; "
          f"killed {100 * share:.1f} % (at least {100 * REQUIRED_SHARE:.0f} % required)")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"valid": len(valid), "killed": len(killed), "share": share, "survivors": survivors,
                               "by_function": by_function}, indent=2) + "\n")
    return 0 if share >= REQUIRED_SHARE else 1


if __name__ == "__main__":
    sys.exit(main())
