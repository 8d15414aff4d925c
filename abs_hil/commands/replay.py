"""`abs-hil replay DIR`: a recorded run's frames through its controller, offline."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from abs_hil.commands.options import Commands
from abs_hil.exitcodes import EXIT_FAULT, EXIT_OK, EXIT_USAGE
from firmware_protocol.yamlconfig import ConfigError


def add_parser(sub: Commands) -> None:
    rep = sub.add_parser("replay", help="re-run a recorded run's controller offline and check its commands",
                         description="Feeds the sensor frames of DIR/can.log back through the controller "
                                     "built from DIR/config.yaml and checks that it produces the "
                                     f"recorded BrakeCommands bit for bit. Exit {EXIT_OK} when they all match.")
    rep.add_argument("run_dir", metavar="DIR")
    rep.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from abs_hil.analysis.replay import replay_run
    try:
        report = replay_run(Path(args.run_dir))
    except (OSError, ConfigError, ValueError) as exc:
        print(f"abs-hil replay: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(report.text)
    return EXIT_OK if report.ok else EXIT_FAULT
