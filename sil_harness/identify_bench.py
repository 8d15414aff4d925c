"""`make bench-identify`: `abs-hil identify` and `rig-sim fit` on plants nobody chose
(sil_harness/random_plants.py), drawn from a seed it prints, each scored against its truth
(sil_harness/fit_score.py): per parameter the worst and the median error, how many plants are
within the tolerance, and how often the fit's printed 95 % interval holds the truth.

Each plant is identified against the emulator running it, in lockstep (the last --realtime
of them in realtime, as a rig is), and fitted from the maker set, with the commands as a user
types them; the truth is read only here. The goals (issue 36): every parameter within its
tolerance on all but one plant in twenty, and the intervals holding the truth for at least
COVERAGE_GOAL of the (plant, parameter) pairs fitted.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from abs_hil.provenance import code_commit, machine_line
from rig_sim.fit import BRAKE, FITTED, JUMP
from rig_sim.plant import load_plant

from .fit_score import BRAKE_START, score
from .random_plants import brake_at_base, describe, draw_plants, param_file_data

BIN = Path(sys.executable).parent
COVERAGE_GOAL = 0.90
MISSES_ALLOWED_PER_20 = 1
# --noisy: 2 % of the rig's frames lost and a count of jitter on both encoders
NOISY = {"drop_tx": 0.02, "encoder_jitter_counts": 1, "seed": 7}
# A lockstep loop waits this long for a reply the emulator dropped (its default, 0.5 s, made
# the 1 600 lost replies of a noisy coast-down 13 minutes); the emulator answers within a ms.
LOST_REPLY_WAIT_S = 0.02
BUS_PORT = 43290  # a port of the bench's own on the host-local bus
# --brake-only: the brake map's runs and the held-out one (35 s of rig time, as the realtime
# test of tests/test_fit.py), and the brake's four parameters fitted from the truth with
# those four at the maker's: what the commands' timing in realtime does to the brake alone.
BRAKE_MAP_RUNS = ("brake_ramps", "validation")
BRAKE_NAMES = tuple(FITTED[i].name for i in BRAKE)


def run_plant(k: int, plant_file: Path, clock: str, noisy: bool, case: Path, port: int = BUS_PORT,
              brake_only: bool = False) -> dict:
    """Identify and fit one plant; its fit's JSON report, with the commands' exit codes and times."""
    sets = ["--set", f"bus.port={port}", "--set", f"emulator.rig.params={plant_file}",
            "--set", f"emulator.lockstep_reply_timeout_s={LOST_REPLY_WAIT_S}"]
    for key, value in (NOISY.items() if noisy else ()):
        sets += ["--set", f"emulator.faults.{key}={value}"]
    which = ["--experiments", ",".join(BRAKE_MAP_RUNS)] if brake_only else []
    t0 = time.monotonic()
    ident = subprocess.run([str(BIN / "abs-hil"), "identify", "--clock", clock, "--rerun", "off", "--quiet", *sets,
                            *which, "--out", str(case / "id")], capture_output=True, text=True)
    out: dict = {"plant": k, "clock": clock, "identify_exit": ident.returncode,
                 "identify_wall_s": round(time.monotonic() - t0, 1)}
    if ident.returncode != 0:
        out["identify_error"] = ident.stderr.strip().splitlines()[-1:] or ["?"]
        return out
    out["rig_time_s"] = json.loads((case / "id" / "identify.json").read_text())["rig_time_s"]
    report = case / "fit.json"
    start = ["--from", "maker"]
    if brake_only:
        (case / "brake_unknown.yaml").write_text(yaml.safe_dump(brake_at_base(yaml.safe_load(plant_file.read_text()))))
        start = ["--from", str(case / "brake_unknown.yaml"), "--only", ",".join(BRAKE_NAMES)]
    fit = subprocess.run([str(BIN / "rig-sim"), "fit", str(case / "id"), *start, "--out",
                          str(case / "fitted.yaml"), "--json", str(report)], capture_output=True, text=True)
    out.update(fit_exit=fit.returncode, fit_output=fit.stdout + fit.stderr)
    if report.exists():
        out["fit"] = json.loads(report.read_text())
    return out


def scored(result: dict, truth_file: Path, case: Path) -> dict:
    """The plant's score from its fit's report (every parameter, whether or not a file was written)."""
    fit = result.get("fit")
    if fit is None:
        return {}
    values = {name: p["fitted"] for name, p in fit["parameters"].items()}
    fitted = case / "as_fitted.yaml"
    data = param_file_data(load_plant(str(truth_file)))  # the truth's every other value: only FITTED move
    for p in FITTED:
        if p.name != JUMP:
            data[p.section][p.name] = values[p.name]
    data["rig"]["brake_dead_zone_duty"] = fit["brake_dead_zone_duty"]
    fitted.write_text(yaml.safe_dump(data))
    ci = {name: p["ci"] for name, p in fit["parameters"].items() if p["ci"] is not None}
    s = score(load_plant(str(fitted)), load_plant(str(truth_file)), ci)
    return {p.name: {"error": p.error, "tolerance": p.tolerance, "within": p.within, "covered": p.covered}
            for p in s.params}


def summary(results: list[dict]) -> tuple[str, bool]:
    """The per-parameter table and whether the goals are met."""
    names = [p.name for p in FITTED] + [BRAKE_START]
    rows = [f"{'parameter':24s} {'worst':>10s} {'median':>10s} {'within':>8s} {'covered':>8s}  (errors: relative, "
            "the jump in N m, the start in PWM steps)"]
    scored_plants = [r["score"] for r in results if r.get("score")]
    n = len(results)
    allowed = MISSES_ALLOWED_PER_20 * n // 20
    ok = len(scored_plants) == n
    covered = total = 0
    for name in names:
        errors = [abs(s[name]["error"]) for s in scored_plants]
        within = sum(s[name]["within"] for s in scored_plants)
        cov = [s[name]["covered"] for s in scored_plants if s[name]["covered"] is not None]
        covered, total = covered + sum(cov), total + len(cov)
        fmt = (lambda x: f"{x:+.3%}") if name not in (JUMP, BRAKE_START) else (lambda x: f"{x:.4f}")
        rows.append(f"{name:24s} {fmt(max(errors)) if errors else '-':>10s} "
                    f"{fmt(statistics.median(errors)) if errors else '-':>10s} {within:>4d}/{n:<3d} "
                    f"{(str(sum(cov)) + '/' + str(len(cov))) if cov else '-':>8s}")
        ok &= n - within <= allowed
    share = covered / total if total else 0.0
    ok &= share >= COVERAGE_GOAL
    written = sum(r.get("fit", {}).get("written", False) for r in results)
    rows.append(f"intervals hold the truth for {covered} of {total} (plant, parameter) pairs: {share:.1%} "
                f"(goal {COVERAGE_GOAL:.0%}); parameter files written for {written} of {n} plants")
    rows.append(f"goals ({n - allowed} of {n} within tolerance for every parameter, coverage): "
                f"{'met' if ok else 'NOT met'}")
    return "\n".join(rows), ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sil_harness.identify_bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=None, help="the plants' seed (default: a new one, printed)")
    parser.add_argument("--plants", type=int, default=20, help="how many plants (default 20)")
    parser.add_argument("--realtime", type=int, default=2,
                        help="the last N plants identified in realtime, as a rig is (default 2)")
    parser.add_argument("--plant", type=int, default=None, metavar="K",
                        help="only plant K (0-based) of the seed's draw, as the whole bench would run it: "
                             "to rerun one that missed (the goals are then that plant's)")
    parser.add_argument("--noisy", action="store_true", help=f"the emulator's faults on every plant: {NOISY}")
    parser.add_argument("--brake-only", action="store_true",
                        help=f"identify only {' and '.join(BRAKE_MAP_RUNS)} and fit only the brake "
                             f"({', '.join(BRAKE_NAMES)}) from the truth with those at the maker's")
    parser.add_argument("--port", type=int, default=BUS_PORT,
                        help=f"the host-local bus's port (default {BUS_PORT}; another for a second bench beside it)")
    parser.add_argument("--json", default=None, metavar="FILE", help="also write every plant's figures here")
    parser.add_argument("--keep", default=None, metavar="DIR", help="keep every plant's runs and fit in DIR")
    args = parser.parse_args(argv)
    if args.plants < 1 or args.realtime < 0:
        parser.error(f"--plants {args.plants}, --realtime {args.realtime}: at least 1 plant, 0 or more in realtime")
    if args.plant is not None and not 0 <= args.plant < args.plants:
        parser.error(f"--plant {args.plant}: the seed's plants are 0 to {args.plants - 1} (--plants {args.plants})")
    seed = args.seed if args.seed is not None else int.from_bytes(os.urandom(4), "little")
    print(f"identify-bench: {machine_line()}, commit {code_commit()}, seed {seed}, {args.plants} plants "
          f"({args.realtime} in realtime){', noisy' if args.noisy else ''}"
          f"{', the brake only' if args.brake_only else ''}"
          + (f", only plant {args.plant}" if args.plant is not None else ""), flush=True)
    maker = load_plant("maker")
    drawn = draw_plants(seed, args.plants, maker)
    results = []
    with tempfile.TemporaryDirectory(prefix="identify-bench-") as tmp:
        root = Path(args.keep) if args.keep else Path(tmp)
        for k, d in enumerate(drawn):
            if args.plant is not None and k != args.plant:
                continue
            case = root / f"plant{k:02d}"
            case.mkdir(parents=True, exist_ok=False)
            truth_file = case / "truth.yaml"
            truth_file.write_text(yaml.safe_dump(param_file_data(d.plant), sort_keys=False))
            clock = "realtime" if k >= args.plants - args.realtime else "lockstep"
            r = run_plant(k, truth_file, clock, args.noisy, case, args.port, args.brake_only)
            r["drawn"] = describe(d.plant, maker)
            r["score"] = scored(r, truth_file, case)
            results.append(r)
            fit = r.get("fit", {})
            misses = [f"{name} {s['error']:+.4g}" for name, s in r["score"].items() if not s["within"]]
            print(f"plant {k:2d} ({clock}): {r['drawn']}", flush=True)
            if "fit" not in r:
                print(f"  identify exit {r['identify_exit']}, fit exit {r.get('fit_exit')}: "
                      f"{r.get('identify_error') or r.get('fit_output', '')[-500:]}", flush=True)
                continue
            print(f"  fit exit {r['fit_exit']}, RMS {fit['rms_counts']:.3f} counts ({fit['above_floor']:.2f} x the "
                  f"floor), CPU {fit['cpu_s']:.0f} s; outside tolerance: {', '.join(misses) or 'none'}"
                  + (f"; refused: {fit['refusal']}" if fit.get("refusal") else ""), flush=True)
    text, ok = summary(results)
    print(f"\nseed {seed}:\n{text}")
    if args.json:
        Path(args.json).write_text(json.dumps({"seed": seed, "machine": machine_line(), "commit": code_commit(),
                                               "results": results}, indent=2, default=str) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
