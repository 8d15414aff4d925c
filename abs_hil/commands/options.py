"""The options several commands share, each spelt once (help text, default, check)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from abs_hil import plugins
from abs_hil.exitcodes import EXIT_USAGE
from abs_hil.runtime.rerun_options import RERUN_MODES, VIEWER_GRPC_URL, RerunOptions
from firmware_protocol.bus import HOST_LOCAL_BUS
from firmware_protocol.contract import OVERSPEED_TRIP_RPM, RIG_DUTY_CLAMP

Commands = argparse._SubParsersAction  # what add_subparsers returns


def add_rerun(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rerun", choices=RERUN_MODES, default=RerunOptions.mode,
                   help="live dashboard: save (default: run.rrd in the run folder), spawn (desktop viewer), "
                        "connect (to --rerun-url), serve (web viewer on 127.0.0.1, URL printed), off. "
                        "Every mode but off also writes run.rrd")
    p.add_argument("--rerun-url", default=VIEWER_GRPC_URL, metavar="URL",
                   help="viewer to connect to with --rerun connect")


def add_junit(p: argparse.ArgumentParser) -> None:
    p.add_argument("--junit", default=None, metavar="FILE",
                   help="also write the runs as JUnit XML (a test case per run and per expectation of its "
                        "expect: block) for Jenkins or GitLab")


def add_out(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--out", default=None, metavar="DIR",
                   help=f"{what} folder (default: a new timestamped folder under runs/)")


def add_cluster(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cluster", default=None, metavar="ADDRESS",
                   help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: a local cluster)")
    p.add_argument("--workers", type=whole(1), default=None, metavar="N",
                   help="workers of the local cluster (default: one per core)")


def add_arm(p: argparse.ArgumentParser) -> None:
    p.add_argument("--arm", action="store_true",
                   help="required by a config that can drive a real rig: one whose bus can reach a CAN adapter "
                        f"(anything but {HOST_LOCAL_BUS}, python-can's virtual "
                        "or a vcan device) or that sets safety.require_arm. Without it nothing is started or "
                        f"sent (exit {EXIT_USAGE}); with it the run must be realtime and within the rig's limits "
                        f"(brake duty clamp at most {RIG_DUTY_CLAMP:g}, overspeed below its {OVERSPEED_TRIP_RPM:g} rpm "
                        "trip)")


def whole(least: int) -> Callable[[str], int]:
    """An argparse type: a whole number of at least `least`."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"{text} must be at least {least}")
        return value
    return parse


def rerun_options(args: argparse.Namespace) -> RerunOptions:
    return RerunOptions(mode=args.rerun, url=args.rerun_url)


def plugin(name: str) -> Callable[[argparse.Namespace], int]:
    """A command of the SIL harness (entry point abs_hil.simulators:NAME), or exit 2 naming the fix."""
    command = plugins.find(name)
    if command is None:
        print(f"abs-hil: the SIL harness is not installed (entry point abs_hil.simulators:{name}); "
              "reinstall the project with 'make venv'", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)
    return command
