"""`rig-sim fit RUN_DIR... --out params.yaml`: arguments in, a parameter file and an exit code out.

Exit 0: written (a parameter with an interval wider than MAX_CI, or a residual well above
the counts' noise floor, is said, and written into the file's header). 1: the fit did not
converge, or starts that end as low as the result put parameters outside its intervals
(named; nothing written). 2: a bad folder, a run of another experiment, no
held-out run, or an --out that exists (nothing written).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

from firmware_protocol.files import AtomicFile, write_text_atomic
from firmware_protocol.identification import HELD_OUT
from firmware_protocol.run_files import RUN_CONFIG

from .bus_record import BadRunFolder, BusRecord, read_bus_record
from .exitcodes import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from .fit import FITTED, JUMP_INDEX, MAX_CI, WEAK, FitResult, fit, peak_of, plant_with, validate, values
from .plant import PARAM_FILE_SUFFIXES, Plant, load_plant
from .replay_c import engine


def run_folders(paths: list[str]) -> list[Path]:
    """The run folders given, an identification folder standing for the runs in it."""
    folders: list[Path] = []
    for text in paths:
        path = Path(text)
        if path.is_dir() and not (path / RUN_CONFIG).exists():
            inner = sorted(p.parent for p in path.glob(f"*/{RUN_CONFIG}"))
            if inner:
                folders += inner
                continue
        folders.append(path)
    return folders


def fit_command(args: argparse.Namespace) -> int:
    out = Path(args.params_out)
    if not out.name.endswith(PARAM_FILE_SUFFIXES):
        return _usage(f"--out {out}: a parameter file ends in {' or '.join(PARAM_FILE_SUFFIXES)}")
    if out.exists() and not args.force:
        return _usage(f"--out {out} exists: give --force to replace it")
    try:
        records = [read_bus_record(p) for p in run_folders(args.run_dirs)]
        base = load_plant(args.start)
    except BadRunFolder as exc:
        return _usage(str(exc))
    except Exception as exc:  # a parameter file that does not load: one line
        return _usage(f"--from {args.start}: {exc}")
    held = [r for r in records if r.program == HELD_OUT]
    fitted = [r for r in records if r.program != HELD_OUT]
    if not held or not fitted:
        return _usage(f"give the runs to fit and a held-out {HELD_OUT} run (abs-hil identify records both; "
                      f"got {', '.join(r.program for r in records)})")
    print(f"fitting {len(args.only.split(',')) if args.only else len(FITTED)} parameters to {len(fitted)} runs "
          f"({sum(r.duration_s for r in fitted):.0f} s of rig time), from {args.start}; held out: "
          f"{', '.join(str(r.path) for r in held)}", flush=True)
    only = [n.strip() for n in args.only.split(",")] if args.only else None
    names = [p.name for p in FITTED]
    if only and (set(only) - set(names) or not only):
        return _usage(f"--only {args.only}: {', '.join(sorted(set(only) - set(names)))} unknown, allowed: "
                      f"{', '.join(names)} (comma-separated)")
    result = fit(base, fitted, max_iterations=args.max_iterations, jobs=args.jobs, only=only)
    fits = [validate(result.plant, r) for r in held]
    print(report(base, result, fits))
    refusal = None
    if not result.converged:
        refusal = (f"did not converge within {args.max_iterations} evaluations a stage ({result.message}); "
                   "no parameter file written")
    elif result.disagree:
        refusal = (f"starts that end as low as the result put {', '.join(result.disagree)} outside its 95 % "
                   "intervals: these runs do not pin one minimum; no parameter file written")
    if args.json:
        write_text_atomic(Path(args.json), json.dumps(result_json(base, result, fits, refusal), indent=2) + "\n")
    if refusal:
        print(f"rig-sim fit: {refusal}", file=sys.stderr)
        return EXIT_FAILURE
    for line in warnings(result):
        print(f"rig-sim fit: {line}", file=sys.stderr)
    write_params(out, args.start, result, fits, records)
    print(f"wrote {out}: rig-sim --params {out}, abs-hil compare --params {out}")
    return EXIT_OK


def result_json(base: Plant, result: FitResult, fits: list[tuple[float, float]], refusal: str | None) -> dict:
    """What --json writes: every figure the report prints, for other tools (and the bench)."""
    return {
        "written": refusal is None, "refusal": refusal,
        "parameters": {p.name: {"section": p.section, "start": float(v0), "fitted": float(v),
                                "ci": float(result.ci[i]) if i in result.fitted else None,
                                "ci_unit": "N m" if i == JUMP_INDEX else "fraction of the value"}
                       for i, (p, v0, v) in enumerate(zip(FITTED, values(base), values(result.plant), strict=True))},
        "brake_dead_zone_duty": result.plant.params.brake_dead_zone_duty,
        "held_out_fit_percent": [list(f) for f in fits],
        "rms_counts": result.cost_counts, "floor_counts": result.floor_counts, "above_floor": result.above_floor,
        "starts": [{"rms_counts": o.cost_counts, "converged": o.converged, "local_minimum": o.local_minimum,
                    "apart": list(o.apart), "values": dict(zip(
                        (p.name for p in FITTED), (float(v) for v in values(plant_with(base, o.coords))), strict=True))}
                   for o in result.starts],
        "disagree": list(result.disagree), "warnings": warnings(result), "converged": result.converged,
        "cpu_s": result.cpu_s, "wall_s": result.wall_s, "engine": engine(),
    }


# A final residual this many times the counts' noise floor is said. On the bench's 20 random
# plants of 2026-12-22 the 19 fits that found the truth's valley ended at 1.02-1.05 times it;
# the one that stopped elsewhere (J1 -9 %, a +20 %, every start there or worse) at 1.31.
FLOOR_WARN = 1.15


def warnings(result: FitResult) -> list[str]:
    """What a file is written with but its user must know: parameters the runs do not pin,
    and a residual well above what the counts' noise allows."""
    out = []
    wide = result.too_wide()
    if wide:
        out.append(f"{', '.join(wide)}: 95 % intervals wider than {MAX_CI:.0%}: not pinned by these runs (written "
                   "with their intervals; docs/model.md says which the programs pin weakly and why)")
    if result.above_floor > FLOOR_WARN:
        out.append(f"RMS residual {result.cost_counts:.2f} counts, {result.above_floor:.2f} times the "
                   f"{result.floor_counts:.2f} counts the counts' noise allows: the model does not follow this rig "
                   "everywhere (its structure, a run disturbed, or a minimum the starts did not leave)")
    return out


def report(base: Plant, result: FitResult, fits: list[tuple[float, float]]) -> str:
    start = values(base)
    widened = {name for o in result.starts for name in o.apart} & set(WEAK)
    lines = [f"{'parameter':30s} {'start':>12s} {'fitted':>12s} {'95% CI':>8s}"]
    for i, (p, v0, v) in enumerate(zip(FITTED, start, values(result.plant), strict=True)):
        interval = f"{interval_text(i, result.ci[i]):>8s}" if i in result.fitted else "   fixed"
        note = "  (as wide as the starts: their split is weakly pinned)" if p.name in widened else ""
        lines.append(f"{p.section + '.' + p.name:30s} {v0:12.5g} {v:12.5g} {interval}{note}")
    rig = result.plant.params
    zero = rig.brake_offset_nm / rig.brake_gain_nm
    lines.append(f"brake map: starts at duty {max(rig.brake_dead_zone_duty, zero):.4f} "
                 f"(dead zone {rig.brake_dead_zone_duty:.4f}, offset / gain {zero:.4f})")
    slip, mu = peak_of(result.plant)
    lines.append(f"friction curve peak: mu {mu:.4f} at slip {slip:.4f}")
    for wheel, road in fits:
        lines.append(f"fit on the held-out run: wheel speed {wheel:.2f} %, road speed {road:.2f} %")
    for k, o in enumerate(result.starts):
        state = ("a local minimum" if o.local_minimum else "as low" + (f", apart on {', '.join(o.apart)}"
                                                                         if o.apart else ", the same values"))
        lines.append(f"start {k + 1} of {len(result.starts)}: RMS {o.cost_counts:.4f} counts, "
                     f"{'converged' if o.converged else 'not converged'}, {state}")
    columns = sum(len(v) for v in result.singular_values)
    lines.append(f"RMS residual {result.cost_counts:.2f} counts, {result.above_floor:.2f} x the counts' noise floor "
                 f"({result.floor_counts:.2f}); Jacobian rank {result.rank} of {columns}, "
                 f"condition {result.condition:.3g}; {result.iterations} Jacobians, {result.evaluations} "
                 f"runs simulated ({engine()}), CPU {result.cpu_s:.0f} s, wall {result.wall_s:.0f} s")
    return "\n".join(lines)


def write_params(out: Path, start: str, result: FitResult, fits: list[tuple[float, float]],
                 records: list[BusRecord]) -> None:
    """The parameter file (rig_sim/plant.py's format), every value explicit, checked by loading it."""
    plant = result.plant
    sections: dict[str, dict[str, float]] = {"rig": {}, "drive": {}, "surface": {}}
    for name in ("rig", "drive", "surface"):
        obj = {"rig": plant.params, "drive": plant.drive, "surface": plant.surface}[name]
        sections[name] = {k: float(v) for k, v in vars(obj).items() if k != "name"}
    header = [f"# rig-sim fit from {start}: {len(records)} runs ({', '.join(sorted({r.program for r in records}))})",
              *(f"# fit on the held-out run: wheel {w:.2f} %, road {r:.2f} %" for w, r in fits),
              "# fitted (95 % interval): " + ", ".join(f"{FITTED[i].name} {interval_text(i, result.ci[i])}"
                                                      for i in result.fitted),
              f"# RMS residual {result.cost_counts:.3f} counts, {result.above_floor:.2f} x the counts' noise floor "
              f"({result.floor_counts:.3f} counts)",
              *(f"# warning: {line}" for line in warnings(result))]
    text = "\n".join(header) + "\n" + yaml.safe_dump(
        {"base": start if start in ("manual", "maker") else "maker", **sections}, sort_keys=False)
    with AtomicFile(out) as fh:
        fh.write(text)
    try:
        load_plant(str(out))
    except Exception:
        out.unlink()
        raise


def interval_text(i: int, ci: float) -> str:
    """A 95 % interval's half-width as printed: in percent of the value, the jump's in N m."""
    return f"{ci:.3g}Nm" if i == JUMP_INDEX else f"{100 * ci:.2f}%"


def _usage(text: str) -> int:
    print(f"rig-sim fit: {text}", file=sys.stderr)
    return EXIT_USAGE
