"""`rig-sim fit RUN_DIR... --out params.yaml`: arguments in, a parameter file and an exit code out.

Exit 0: written. 1: the fit did not converge, or some interval is wider than MAX_CI (the
parameters named; nothing written). 2: a bad folder, a run of another experiment, no
held-out run, or an --out that exists (nothing written).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from firmware_protocol.files import AtomicFile
from firmware_protocol.identification import HELD_OUT

from .bus_record import RUN_CONFIG, BadRunFolder, BusRecord, read_bus_record
from .fit import FITTED, MAX_CI, FitResult, fit, peak_of, validate, values
from .plant import PARAM_FILE_SUFFIXES, Plant, load_plant

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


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
    except Exception as exc:  # noqa: BLE001 - a parameter file that does not load: one line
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
    if not result.converged:
        print(f"rig-sim fit: did not converge within {args.max_iterations} evaluations a stage ({result.message}); "
              f"no parameter file written", file=sys.stderr)
        return EXIT_FAILED
    wide = result.too_wide()
    if wide:
        print(f"rig-sim fit: confidence intervals wider than {MAX_CI:.0%}: {', '.join(wide)} (not identifiable "
              f"from these runs); no parameter file written", file=sys.stderr)
        return EXIT_FAILED
    write_params(out, args.start, result, fits, records)
    print(f"wrote {out}: rig-sim --params {out}, abs-hil compare --params {out}")
    return EXIT_OK


def report(base: Plant, result: FitResult, fits: list[tuple[float, float]]) -> str:
    start = values(base)
    lines = [f"{'parameter':22s} {'start':>12s} {'fitted':>12s} {'95% CI':>8s}"]
    for i, (p, v0, v, ci) in enumerate(zip(FITTED, start, values(result.plant), result.ci_rel, strict=True)):
        interval = f"{100 * ci:7.2f}%" if i in result.fitted else "   fixed"
        lines.append(f"{p.section + '.' + p.name:30s} {v0:12.5g} {v:12.5g} {interval}")
    slip, mu = peak_of(result.plant)
    lines.append(f"friction curve peak: mu {mu:.4f} at slip {slip:.4f}")
    for wheel, road in fits:
        lines.append(f"fit on the held-out run: wheel speed {wheel:.2f} %, road speed {road:.2f} %")
    lines.append(f"RMS residual {result.cost_counts:.2f} counts; Jacobian rank {result.rank} of {len(result.fitted)}, "
                 f"condition {result.condition:.3g}; {result.iterations} Jacobians, {result.evaluations} "
                 f"runs simulated, CPU {result.cpu_s:.0f} s, wall {result.wall_s:.0f} s")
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
              "# fitted (95 % interval): " + ", ".join(f"{FITTED[i].name} {100 * result.ci_rel[i]:.2g} %"
                                                      for i in result.fitted)]
    text = "\n".join(header) + "\n" + yaml.safe_dump(
        {"base": start if start in ("manual", "maker") else "maker", **sections}, sort_keys=False)
    with AtomicFile(out) as fh:
        fh.write(text)
    try:
        load_plant(str(out))
    except Exception:
        out.unlink()
        raise


def _usage(text: str) -> int:
    print(f"rig-sim fit: {text}", file=sys.stderr)
    return EXIT_USAGE
