"""`abs-hil export DIR --to FORMAT`: a finished run's folder for the lab's own tools."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from abs_hil.commands.options import Commands
from abs_hil.exitcodes import EXIT_OK, EXIT_UNAVAILABLE, EXIT_USAGE
from abs_hil.export.formats import FORMATS


def add_parser(sub: Commands) -> None:
    exp = sub.add_parser(
        "export", help="a finished run's folder as MF4, MAT, BLF, ASC or parquet, for the lab's own tools",
        description="Reads DIR (config.yaml, summary.json, run.json, trace.csv, can.log and, for an emulated run, "
                    "truth.csv), checks it whole and writes one export beside it (or to --out): mf4, ASAM MDF 4 "
                    "with the frames as CAN bus logging, the DBC attached, and the traces as channel groups "
                    "with units (asammdf GUI, CANape); mat, a MATLAB v5 file of structs (load run.mat); blf "
                    "or asc, the frames for CANalyzer/CANoe; parquet, a folder of trace, truth and frames "
                    f"tables (pandas). Exit {EXIT_OK} written, {EXIT_USAGE} for a folder or file that is "
                    f"missing, truncated or corrupt, or an --out that exists (nothing is written), "
                    f"{EXIT_UNAVAILABLE} when the format's library is not installed (the export extra).")
    exp.add_argument("run_dir", metavar="DIR")
    exp.add_argument("--to", required=True, choices=tuple(FORMATS), help="the format")
    exp.add_argument("--out", default=None, metavar="FILE",
                     help="where to write it (default in DIR: "
                          + ", ".join(f.default_name for f in FORMATS.values()) + "; parquet's is a folder)")
    exp.add_argument("--force", action="store_true", help="replace an --out that exists")
    exp.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from abs_hil.export.formats import ExportUnavailable
    from abs_hil.export.formats import export as export_run
    from abs_hil.export.mat import MatTooLarge
    from abs_hil.records.run_folder import UnreadableRunFolder
    try:
        out = export_run(Path(args.run_dir), args.to, Path(args.out) if args.out else None, args.force)
    except (UnreadableRunFolder, MatTooLarge) as exc:
        print(f"abs-hil export: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ExportUnavailable as exc:
        print(f"abs-hil export: {exc}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    except OSError as exc:
        print(f"abs-hil export: {exc.filename or args.out}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    print(out)
    return EXIT_OK
