"""`make bench-identify`: the identification's figures (issue 28) on a plant the fit does
not know (tests/data/moved_rig.yaml): `abs-hil identify` against the emulator running
it, `rig-sim fit` from the manual set, and each fitted value against the truth; clean,
and with 2 % of the rig's frames lost and a one-count jitter on both encoders. The
commands as a user types them; the truth is read only here, to score the fit.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from abs_hil.provenance import code_commit, machine_line
from rig_sim.fit import FITTED, peak_of, values
from rig_sim.plant import load_plant

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parent.parent
MOVED_RIG = ROOT / "tests" / "data" / "moved_rig.yaml"
CASES = {"clean": {}, "noisy": {"drop_tx": 0.02, "encoder_jitter_counts": 1, "seed": 7}}
# A lockstep loop waits this long for a reply the emulator dropped (its default, 0.5 s, made
# the noisy case's 1 600 lost replies of the coast-down alone 13 minutes); the emulator on
# this host answers within a millisecond.
LOST_REPLY_WAIT_S = 0.02


def _emulator_config(tmp: Path, faults: dict, clock: str) -> Path:
    data = yaml.safe_load((ROOT / "configs" / "emulator.yaml").read_text())
    data["rig"]["params"] = str(MOVED_RIG)
    data["clock"] = clock
    data["faults"].update(faults)
    path = tmp / "emulator.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def run_case(name: str, faults: dict, clock: str, tmp: Path) -> dict:
    case = tmp / name
    case.mkdir()
    emulator = _emulator_config(case, faults, clock)
    ident = subprocess.run([str(BIN / "abs-hil"), "identify", "--clock", clock, "--rerun", "off", "--quiet",
                            "--set", f"emulator.config={emulator}", "--set",
                            f"emulator.lockstep_reply_timeout_s={LOST_REPLY_WAIT_S}", "--out", str(case / "id")],
                           capture_output=True, text=True)
    if ident.returncode != 0:
        raise SystemExit(f"identify-bench: abs-hil identify ({name}) failed: {ident.stderr[-500:]}")
    rig_time = json.loads((case / "id" / "identify.json").read_text())["rig_time_s"]
    start = time.monotonic()
    fit = subprocess.run([str(BIN / "rig-sim"), "fit", str(case / "id"), "--from", "manual", "--out",
                          str(case / "params.yaml")], capture_output=True, text=True)
    wall = time.monotonic() - start
    cpu = re.search(r"CPU (\d+) s", fit.stdout)
    fits = re.findall(r"wheel speed ([\d.-]+) %, road speed ([\d.-]+) %", fit.stdout)
    result = {"case": name, "faults": faults, "rig_time_s": rig_time, "fit_exit": fit.returncode,
              "fit_wall_s": round(wall, 1), "fit_cpu_s": int(cpu.group(1)) if cpu else None,
              "fit_percent": [float(x) for x in fits[0]] if fits else None, "fit_output": fit.stdout}
    # Scored from the values it printed: a fit that wrote no file (exit 1) is scored too.
    printed = dict(re.findall(r"^\w+\.(\w+) +\S+ +(\S+) ", fit.stdout, re.MULTILINE))
    if len(printed) == len(FITTED):
        truth = load_plant(str(MOVED_RIG))
        result["error_percent"] = {p.name: round(100 * (float(printed[p.name]) / t - 1), 3)
                                   for p, t in zip(FITTED, values(truth), strict=True)}
        peak = re.search(r"peak: mu ([\d.]+) at slip ([\d.]+)", fit.stdout)
        ts, tm = peak_of(truth)
        if peak:
            result["peak_slip_error"] = round(float(peak.group(2)) - ts, 4)
            result["peak_mu_error_percent"] = round(100 * (float(peak.group(1)) / tm - 1), 3)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sil_harness.identify_bench", description=__doc__)
    parser.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                        help="the identification's clock (realtime: 3.3 min of rig time a case)")
    parser.add_argument("--cases", default=",".join(CASES), help=f"which of {', '.join(CASES)}")
    parser.add_argument("--json", default=None, metavar="FILE", help="also write the figures here")
    args = parser.parse_args(argv)
    print(f"identify-bench: {machine_line()}, commit {code_commit()}, clock {args.clock}")
    results = []
    with tempfile.TemporaryDirectory(prefix="identify-bench-") as tmp:
        for name in args.cases.split(","):
            r = run_case(name, CASES[name], args.clock, Path(tmp))
            results.append(r)
            print(f"\n{name} ({r['faults'] or 'no faults'}): rig time {r['rig_time_s']:.0f} s, fit exit "
                  f"{r['fit_exit']}, {r['fit_wall_s']:.0f} s wall, {r['fit_cpu_s']} s CPU, fit on the held-out run "
                  f"{r['fit_percent']}")
            for key, err in r.get("error_percent", {}).items():
                print(f"  {key:24s} {err:+8.3f} %")
            if "peak_slip_error" in r:
                print(f"  peak slip error {r['peak_slip_error']:+.4f}, "
                      f"peak mu error {r['peak_mu_error_percent']:+.3f} %")
            else:
                print(r["fit_output"][-1500:])
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
