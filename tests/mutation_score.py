"""`make mutation`: mutation testing of the safety core with mutmut (PyPI), and its score.

    python tests/mutation_score.py run      mutate, test, then report (about 3 min here)
    python tests/mutation_score.py report   report the last run (mutants/ from mutmut)

The scope, one home for it: three whole files, and the safety functions of two more (the
range and threshold checks, the watchdog, the trips and clamps). mutmut runs only the
in-process tests named in pyproject.toml ([tool.mutmut]): a test that starts a subprocess
imports the unmutated package, so its kills would not count. Exit 1 below 90 % killed.
"""

from __future__ import annotations

import collections
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MUTMUT = str(Path(sys.executable).with_name("mutmut"))
WHOLE_FILES = ("abs_hil.safety.supervisor", "firmware_protocol.e2e", "firmware_protocol.receiver")
SAFETY_FUNCTIONS = {
    "abs_hil.safety.cycle.xǁControlCycleǁ": ("begin", "_check_thresholds", "_duty_in_range", "force_safe",
                                             "fail_internal"),
    "rig_sim.firmware_core.xǁFirmwareCoreǁ": ("on_frame", "tick", "_command", "_apply_outputs", "_enter_safe",
                                              "_enter_full_brake", "_bad_frame"),
    "firmware_protocol.contract.xǁStandstillǁ": ("__init__", "reset", "update"),  # the STOPPED criterion
}
PATTERNS = [f"{m}*" for m in WHOLE_FILES] + [f"{cls}{f}__*" for cls, fs in SAFETY_FUNCTIONS.items() for f in fs]
REQUIRED_SHARE = 0.90


def in_scope(name: str) -> bool:
    return any(re.fullmatch(p.replace("*", ".*"), name) for p in PATTERNS)


def report() -> int:
    out = subprocess.run([MUTMUT, "results", "--all", "true"], cwd=ROOT, capture_output=True, text=True).stdout
    by_status: collections.Counter = collections.Counter()
    by_function: dict = collections.defaultdict(collections.Counter)
    not_killed = []
    for line in out.splitlines():
        m = re.match(r"\s*(\S+): (.+)$", line)
        if not m or not in_scope(m.group(1)):
            continue
        name, status = m.groups()
        by_status[status] += 1
        by_function[name.split("__mutmut")[0]][status] += 1
        if status != "killed":
            not_killed.append((name, status))
    total = sum(by_status.values())
    if not total:
        print("mutation_score: no mutants in scope: run `python tests/mutation_score.py run` first", file=sys.stderr)
        return 2
    share = by_status["killed"] / total
    for function, counts in sorted(by_function.items()):
        print(f"  {function}: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
    for name, status in not_killed:
        print(f"  not killed ({status}): {name}")
    print(f"mutants in scope: {total}; " + ", ".join(f"{n} {s}" for s, n in sorted(by_status.items()))
          + f"; killed {100 * share:.1f} % (at least {100 * REQUIRED_SHARE:.0f} % required)")
    return 0 if share >= REQUIRED_SHARE else 1


def run() -> int:
    subprocess.run(["rm", "-rf", str(ROOT / "mutants")], check=True)
    done = subprocess.run([MUTMUT, "run", *PATTERNS], cwd=ROOT, stdout=subprocess.DEVNULL)
    if done.returncode:
        print(f"mutation_score: mutmut run exited {done.returncode}", file=sys.stderr)
        return 2
    return report()


if __name__ == "__main__":
    if sys.argv[1:] not in (["run"], ["report"]):
        print("usage: python tests/mutation_score.py run|report", file=sys.stderr)
        sys.exit(2)
    sys.exit(run() if sys.argv[1] == "run" else report())
