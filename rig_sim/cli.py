"""`rig-sim`: the rig emulator's command line."""

from __future__ import annotations

import argparse
import sys

from .friction import ROADS, peak, reference_table
from .open_loop import OpenLoopRun, simulate, write_csv
from .params import PARAM_SETS


def _positive(text: str) -> float:
    value = _number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text} must be > 0")
    return value


def _non_negative(text: str) -> float:
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text} must be >= 0")
    return value


def _duty(text: str) -> float:
    value = _number(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text} is not a duty, allowed [0, 1]")
    return value


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rig-sim",
        description="Emulator of the two-wheel laboratory ABS rig (Inteco-style).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    ol = sub.add_parser(
        "open-loop", help="identification run without controller: constant brake, CSV trace",
        description="Both wheels start at --omega0; a constant brake duty (through the "
                    "actuator: dead zone, 12-bit PWM, lag c31) or a constant torque "
                    "(--brake-torque, no actuator) is applied; one CSV row per millisecond.")
    ol.add_argument("--params", choices=sorted(PARAM_SETS), default="maker",
                    help="rig parameter set: 'manual' (paper Table 2) or 'maker' (default)")
    ol.add_argument("--road", choices=sorted(ROADS), default="rig",
                    help="friction curve (default: the rig's own, paper eq. 6)")
    ol.add_argument("--omega0", type=_non_negative, default=180.0, metavar="RADPS",
                    help="initial speed of both wheels [rad/s] (default 180)")
    brake = ol.add_mutually_exclusive_group()
    brake.add_argument("--brake-duty", type=_duty, default=None, metavar="U",
                       help="brake PWM duty in [0, 1] (default 1.0)")
    brake.add_argument("--brake-torque", type=_non_negative, default=None, metavar="NM",
                       help="apply this brake torque [N m] directly, no actuator model")
    ol.add_argument("--duty-clamp", type=_duty, default=1.0, metavar="U",
                    help="driver duty clamp: 1.0 simulation (default), 0.7 the real rig")
    ol.add_argument("--duration", type=_positive, default=2.0, metavar="S",
                    help="simulated time [s] (default 2.0)")
    ol.add_argument("--out", required=True, metavar="CSV", help="trace file to write")

    roads = sub.add_parser("roads", help="list friction curves with their peak (reference) slip")
    roads.add_argument("--speeds", type=_non_negative, nargs="+", default=[0, 5, 10, 15, 20, 25],
                       metavar="MPS", help="speeds of the reference table [m/s]")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "open-loop":
        duty = 1.0 if args.brake_duty is None and args.brake_torque is None else args.brake_duty
        run = OpenLoopRun(params=args.params, road=args.road, omega0_radps=args.omega0,
                          brake_duty=duty, brake_torque_nm=args.brake_torque,
                          duration_s=args.duration, duty_clamp=args.duty_clamp)
        rows = simulate(run)
        try:
            write_csv(args.out, rows)
        except OSError as exc:
            print(f"rig-sim: cannot write {args.out}: {exc.strerror}", file=sys.stderr)
            return 1
        print(f"wrote {len(rows)} rows to {args.out}")
        return 0
    for name, curve in ROADS.items():
        slip, mu = peak(curve, 0.0)
        table = ", ".join(f"{v:g}: {s:.4f}" for v, s in reference_table(curve, tuple(args.speeds)))
        print(f"{name:24s} peak mu {mu:.4f} at slip {slip:.4f}  reference by speed [m/s]: {table}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
