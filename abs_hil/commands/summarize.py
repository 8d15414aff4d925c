"""`abs-hil summarize DIR`: a run's summary.json recomputed from its folder alone."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from abs_hil.commands.options import Commands
from abs_hil.exitcodes import EXIT_FAULT, EXIT_OK, EXIT_USAGE
from firmware_protocol.run_files import RUN_CONFIG, RUN_RECORD, SUMMARY
from firmware_protocol.yamlconfig import ConfigError


def add_parser(sub: Commands) -> None:
    summ = sub.add_parser("summarize", help="recompute a run's summary.json from its folder alone",
                          description="Recomputes DIR/summary.json from DIR's config.yaml, run.json, trace.csv, "
                                      "truth.csv (absent for a real rig), telemetry.json and emulator.json: byte "
                                      "for byte what the run wrote, or what a newer abs-hil makes of an old run. "
                                      "Prints the summary; --write replaces DIR/summary.json (atomically), "
                                      f"--check only compares (exit {EXIT_FAULT} if it differs). Exit "
                                      f"{EXIT_USAGE} for a folder that is not a run's.")
    summ.add_argument("run_dir", metavar="DIR")
    mode = summ.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help="replace DIR/summary.json")
    mode.add_argument("--check", action="store_true", help="compare with DIR/summary.json, write nothing")
    summ.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from abs_hil.analysis.summary import summarize as summarize_run
    from abs_hil.analysis.summary_text import summary_text
    from firmware_protocol.files import write_text_atomic
    run_dir = Path(args.run_dir)
    for name in (RUN_CONFIG, RUN_RECORD):
        if not (run_dir / name).is_file():
            print(f"abs-hil summarize: {run_dir / name} not found: DIR must be the folder of an abs-hil run "
                  f"(runs since this command was added write {RUN_RECORD})", file=sys.stderr)
            return EXIT_USAGE
    try:
        text = summary_text(summarize_run(run_dir))
    except (OSError, ConfigError, ValueError, KeyError) as exc:
        print(f"abs-hil summarize: {run_dir}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.check:
        old = run_dir / SUMMARY
        same = old.is_file() and old.read_text() == text
        print(f"{old}: {'the same' if same else 'differs from what the folder gives'}")
        return EXIT_OK if same else EXIT_FAULT
    if args.write:
        write_text_atomic(run_dir / SUMMARY, text)
    print(text, end="")
    return EXIT_OK
