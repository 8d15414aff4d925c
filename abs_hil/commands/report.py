"""`abs-hil report DIR`: one self-contained HTML page of a run, a campaign or a bench."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from abs_hil.commands.options import Commands
from abs_hil.exitcodes import EXIT_OK, EXIT_USAGE


def add_parser(sub: Commands) -> None:
    rep = sub.add_parser(
        "report", help="one self-contained HTML page of a run's, a campaign's or a bench's folder",
        description="Writes DIR/report.html (or --out), which opens offline: for a HIL run the paper-style "
                    "figures (slip and its reference, speeds, PD and NFFC torque, the learnt weights, the "
                    "phases shaded), the timing against the 0.8 ms reply deadline, the verdict, the summary, "
                    "the config and the machine, date and commit of the run; for a campaign or a bench a row "
                    f"per run. Exit {EXIT_OK} written, {EXIT_USAGE} for a folder that is not one of those.")
    rep.add_argument("run_dir", metavar="DIR")
    rep.add_argument("--out", default=None, metavar="FILE", help="where to write it (default DIR/report.html)")
    rep.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from abs_hil.analysis.report import write_report
    from abs_hil.records.run_folder import UnreadableRunFolder
    try:
        out = write_report(Path(args.run_dir), Path(args.out) if args.out else None)
    except (UnreadableRunFolder, OSError, json.JSONDecodeError, KeyError) as exc:
        print(f"abs-hil report: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(out)
    return EXIT_OK
