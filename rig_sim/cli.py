"""`rig-sim`: the rig emulator's command line."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections.abc import Callable
from pathlib import Path

import firmware_protocol.no_asammdf  # noqa: F401  # before python-can: see that module
from firmware_protocol.bus import HOST_LOCAL_BUS, BusUnavailable
from firmware_protocol.contract import RIG_DUTY_CLAMP
from firmware_protocol.diagnostics import show_project_logs
from firmware_protocol.realtime import RealtimeConfig
from firmware_protocol.run_files import TRUTH_RRD
from firmware_protocol.yamlconfig import ConfigError, add_set_option, load_with_sets

from .actuator import SIMULATION_DUTY_CLAMP
from .config import FIRMWARE_DEFAULT, EmulatorConfig
from .exitcodes import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from .faults import FaultEvent
from .friction import ROADS, peak, reference_table
from .open_loop import OpenLoopRun, simulate, write_csv
from .plant import check_params


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _checked(test: Callable[[float], bool], problem: str) -> Callable[[str], float]:
    """An argparse type: a finite number for which test(value) holds, else `problem`."""
    def parse(text: str) -> float:
        value = _number(text)
        if not test(value):
            raise argparse.ArgumentTypeError(f"{text} {problem}")
        return value
    return parse



def _params(text: str) -> str:
    """An argparse type: a published parameter set's name or a parameter file that loads."""
    try:
        check_params(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _counts(text: str) -> int:
    """An argparse type: a whole number of encoder counts, 0 to 1000."""
    if not text.isdigit() or int(text) > 1000:
        raise argparse.ArgumentTypeError(f"{text} is not a whole number of counts in [0, 1000]")
    return int(text)


def _checked_list(allowed: tuple[str, ...]) -> Callable[[str], tuple[str, ...]]:
    def parse(text: str) -> tuple[str, ...]:
        items = tuple(x.strip() for x in text.split(","))
        bad = [x for x in items if x not in allowed]
        if bad or not items:
            raise argparse.ArgumentTypeError(f"{', '.join(bad) or text!r}: allowed {', '.join(allowed)}, "
                                             "comma-separated")
        return items
    return parse


_positive = _checked(lambda v: v > 0, "must be > 0")
_non_negative = _checked(lambda v: v >= 0, "must be >= 0")
_duty = _checked(lambda v: 0.0 <= v <= 1.0, "is not a duty, allowed [0, 1]")
_fraction = _checked(lambda v: 0.0 <= v <= 1.0, "is not a fraction, allowed [0, 1]")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rig-sim",
        description="Emulator of the two-wheel laboratory ABS rig (Inteco-style). Without a "
                    "command it joins the CAN bus and behaves like the rig's firmware "
                    "(firmware_protocol/README.md) until SIGINT/SIGTERM/SIGHUP. The options before "
                    "a command are the emulator's. Exit codes: 0 clean stop, 1 runtime failure (e.g. "
                    "the bus cannot be opened), 2 bad config or arguments.")
    parser.add_argument("--config", metavar="YAML", help="emulator config (default: built-in "
                        "defaults, the same as configs/emulator.yaml)")
    add_set_option(parser)
    parser.add_argument("--interface", help="python-can interface, overrides the config's bus")
    parser.add_argument("--channel",
                        help=f"bus channel: a group address on {HOST_LOCAL_BUS}; vcan0 or can0 on socketcan")
    parser.add_argument("--port", type=int,
                        help=f"port on {HOST_LOCAL_BUS}; buses on one host differ by channel or port")
    parser.add_argument("--params", dest="emulator_params", type=_params, metavar="NAME|FILE",
                        help="the rig's parameters: manual, maker or a parameter file (overrides rig.params)")
    parser.add_argument("--clock", choices=("realtime", "lockstep"),
                        help="realtime: physics on the host clock; lockstep: one period per command")
    parser.add_argument("--firmware", choices=("c", "python"),
                        help=f"the firmware core to run: c, the code a rig runs (firmware/core/, built on first use "
                             f"with cc), or python, its twin, equal byte for byte (default {FIRMWARE_DEFAULT}; "
                             "docs/firmware.md)")
    parser.add_argument("--out", metavar="DIR", help="write the truth trace (truth.csv) and "
                        "emulator.json here on exit")
    _add_duration(parser, "duration", None, "stop by itself after S seconds of firmware time")
    parser.add_argument("--fifo", type=int, default=0, metavar="PRIO",
                        help="run under SCHED_FIFO at this priority (best effort; reported); realtime clock only")
    parser.add_argument("--cpu", type=int, default=None, help="pin the emulator to this CPU (best effort)")
    parser.add_argument("--rerun-recording-id", metavar="ID",
                        help="log the truth (true slip, speeds, brake torque, duties, state) live into "
                             "this Rerun recording, the controller's, as DIR/truth.rrd (needs --out); "
                             "abs-hil passes its own")
    parser.add_argument("--rerun-url", metavar="URL",
                        help="also stream that truth to the viewer at this gRPC URL (rerun+http://...)")
    parser.add_argument("--stop-with-parent", action="store_true",
                        help="stop, as on SIGTERM, when the process that started rig-sim is gone "
                             "(abs-hil passes this to the emulator it starts)")
    faults = parser.add_argument_group("fault injection (seeded, reproducible)")
    faults.add_argument("--seed", type=int, help="random seed of the fault decisions")
    faults.add_argument("--drop-rx", type=_fraction, metavar="F", help="fraction of BrakeCommands lost")
    faults.add_argument("--drop-tx", type=_fraction, metavar="F", help="fraction of outgoing frames lost")
    faults.add_argument("--delay-fraction", type=_fraction, metavar="F", help="fraction of replies delayed")
    faults.add_argument("--delay-ms", type=_non_negative, metavar="MS", help="delay of those replies")
    faults.add_argument("--corrupt", type=_fraction, metavar="F", help="fraction of outgoing frames with a flipped bit")
    faults.add_argument("--duplicate", type=_fraction, metavar="F", help="fraction of outgoing frames sent twice")
    faults.add_argument("--glitch", type=_fraction, metavar="F", help="fraction of encoder samples glitched")
    faults.add_argument("--encoder-jitter", type=_counts, metavar="N",
                        help="each encoder sample off by a uniform whole count in [-N, N] (N=1: a real encoder's "
                             "one-count jitter)")
    faults.add_argument("--stall", nargs=2, type=_non_negative, metavar=("AT_S", "MS"), action="append",
                        help="the firmware stalls for MS milliseconds at AT_S seconds (repeatable)")
    faults.add_argument("--drop-window", nargs=2, type=_non_negative, metavar=("AT_S", "MS"), action="append",
                        help="drop every frame in both directions for MS ms at AT_S s (repeatable)")
    sub = parser.add_subparsers(dest="command", required=False, metavar="COMMAND")

    ol = sub.add_parser(
        "open-loop", help="identification run without controller: constant brake, CSV trace",
        description="Both wheels start at --omega0; a constant brake duty (through the "
                    "actuator: dead zone, 12-bit PWM, lag c31) or a constant torque "
                    "(--brake-torque, no actuator) is applied; one CSV row per millisecond.")
    ol.add_argument("--params", type=_params, default="maker", metavar="NAME|FILE",
                    help="rig parameter set: 'manual' (paper Table 2), 'maker' (default) or a parameter file "
                         "(rig_sim/plant.py: what rig-sim fit writes)")
    ol.add_argument("--road", choices=sorted(ROADS), default="rig",
                    help="friction curve (default: the rig's own, paper eq. 6)")
    ol.add_argument("--omega0", type=_non_negative, default=180.0, metavar="RADPS",
                    help="initial speed of both wheels [rad/s] (default 180)")
    brake = ol.add_mutually_exclusive_group()
    brake.add_argument("--brake-duty", type=_duty, default=None, metavar="U",
                       help="brake PWM duty in [0, 1] (default 1.0)")
    brake.add_argument("--brake-torque", type=_non_negative, default=None, metavar="NM",
                       help="apply this brake torque [N m] directly, no actuator model")
    ol.add_argument("--duty-clamp", type=_duty, default=SIMULATION_DUTY_CLAMP, metavar="U",
                    help=f"driver duty clamp: {SIMULATION_DUTY_CLAMP:.1f} simulation (default), "
                         f"{RIG_DUTY_CLAMP:.1f} the real rig")
    _add_duration(ol, "open_loop_duration", 2.0, "simulated time [s] (default 2.0)")
    ol.add_argument("--out", dest="csv", required=True, metavar="CSV", help="trace file to write")

    bench = sub.add_parser("bench", help="benchmark: reply latency, drift and CPU of the realtime emulator",
                           description="Starts rig-sim in realtime on a bus of its own and drives it "
                                       "with 1 ms commands; prints reply latency p50/p99, clock drift "
                                       "and CPU use.")
    _add_duration(bench, "bench_duration", 60.0, "run length (default 60 s)")
    bench.add_argument("--firmwares", default=FIRMWARE_DEFAULT, metavar="LIST",
                       type=_checked_list(("c", "python")),
                       help="the firmware cores to run, one run each in this order, e.g. c,python,c,python "
                            f"(an interleaved A/B; default {FIRMWARE_DEFAULT})")

    fit = sub.add_parser(
        "fit", help="fit the rig model to identification runs (abs-hil identify): a parameter file",
        description="Re-runs each run's BrakeCommands (can.log) through this emulator's own firmware and physics "
                    "and fits, by least squares on the encoder counts received, the parameters that "
                    "docs/model.md lists (\"Identifying your rig\"): the upper wheel's inertia, both wheels' "
                    "viscous and static friction, the brake map and its lag, the drive motor, the friction "
                    "curve; geometry, the road wheel's inertia and the normal load stay at --from's. Prints "
                    "each value with its 95 % confidence interval, the fit in percent (normalised RMSE of "
                    "wheel and road speed, as MATLAB's compare) on the held-out validation run, where each of "
                    "its starts ended and the residual against the counts' own noise floor, and writes --out, "
                    "which rig-sim --params, open-loop, abs-hil simulate and campaigns take. Never reads "
                    "truth.csv. Exit 0 written (a parameter the runs pin only loosely, or a residual well above "
                    "the floor, is said and noted in the file); 1 not converged, or starts that end as low as "
                    "the result put parameters outside its intervals (named; nothing written); 2 a bad folder, "
                    "a run of another experiment, no held-out run, or an --out that exists (nothing written).")
    fit.add_argument("run_dirs", nargs="+", metavar="RUN_DIR",
                     help="run folders of abs-hil identify, or its folder (all its runs)")
    fit.add_argument("--out", dest="params_out", required=True, metavar="PARAMS.yaml",
                     help="the parameter file to write")
    fit.add_argument("--force", action="store_true", help="replace an --out that exists")
    fit.add_argument("--from", dest="start", type=_params, default="maker", metavar="NAME|FILE",
                     help="the parameter set the fit starts from, and whose fixed parameters it keeps "
                          "(default maker)")
    fit.add_argument("--max-iterations", type=int, default=60, metavar="N",
                     help="residual evaluations per stage at most (default 60); the fit has converged when its "
                          "last two stages have (the curve on its points, the rest on the runs)")
    fit.add_argument("--only", default=None, metavar="NAME,...",
                     help="fit only these parameters, the rest kept at --from's (e.g. the brake_* after a brake "
                          "service, from the last fit's file)")
    fit.add_argument("--jobs", type=int, default=2, metavar="N",
                     help="processes for the Jacobian's columns (default 2)")
    fit.add_argument("--json", default=None, metavar="FILE",
                     help="also write every figure of the report here as JSON (written whether or not the "
                          "parameter file is)")

    roads = sub.add_parser("roads", help="list friction curves with their peak (reference) slip")
    roads.add_argument("--speeds", type=_non_negative, nargs="+", default=[0, 5, 10, 15, 20, 25],
                       metavar="MPS", help="speeds of the reference table [m/s]")
    return parser


def _add_duration(parser: argparse.ArgumentParser, dest: str, default: float | None, help_text: str) -> None:
    """--duration, in a dest of its own per command (the emulator's is not open-loop's)."""
    parser.add_argument("--duration", dest=dest, type=_positive, default=default, metavar="S", help=help_text)


def _emulator_options_given(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[str]:
    """The emulator's options (those before a command) that differ from their defaults."""
    return [a.option_strings[0] for a in parser._actions
            if a.option_strings and a.dest not in ("help", "command") and getattr(args, a.dest, None) != a.default]


def emulator_config(args: argparse.Namespace) -> EmulatorConfig:
    cfg = load_with_sets(EmulatorConfig, args.config, args.set)
    bus = {k: v for k, v in (("interface", args.interface), ("channel", args.channel),
                             ("port", args.port)) if v is not None}
    if bus:
        try:
            cfg = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, **bus))
        except ValueError as exc:
            raise ConfigError(f"command line: {exc}") from None
    if args.clock:
        cfg = dataclasses.replace(cfg, clock=args.clock)
    if args.firmware:
        cfg = dataclasses.replace(cfg, firmware=args.firmware)
    if args.emulator_params:
        try:
            cfg = dataclasses.replace(cfg, rig=dataclasses.replace(cfg.rig, params=args.emulator_params))
        except ValueError as exc:
            raise ConfigError(f"--params {args.emulator_params}: {exc}") from None
    f = cfg.faults
    changes = {k: v for k, v in (("seed", args.seed), ("drop_rx", args.drop_rx), ("drop_tx", args.drop_tx),
                                 ("delay_fraction", args.delay_fraction), ("corrupt", args.corrupt),
                                 ("duplicate", args.duplicate), ("glitch", args.glitch),
                                 ("encoder_jitter_counts", args.encoder_jitter)) if v is not None}
    if args.delay_ms is not None:
        changes["delay_s"] = args.delay_ms / 1000
    events = [FaultEvent(at, "stall", ms / 1000) for at, ms in args.stall or ()]
    events += [FaultEvent(at, "drop", ms / 1000) for at, ms in args.drop_window or ()]
    if events:
        changes["timeline"] = f.timeline + tuple(events)
    return dataclasses.replace(cfg, faults=dataclasses.replace(f, **changes)) if changes else cfg


def main(argv: list[str] | None = None) -> int:
    show_project_logs()  # diagnostics on stderr
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        return _run_emulator(args)
    given = _emulator_options_given(parser, args)
    if given:
        parser.error(f"{', '.join(given)}: options of the emulator (rig-sim without a command), "
                     f"not of '{args.command}'")
    if args.command == "bench":
        from .reply_bench import main as bench_main
        return bench_main(args.bench_duration, args.firmwares)
    if args.command == "open-loop":
        duty = 1.0 if args.brake_duty is None and args.brake_torque is None else args.brake_duty
        run = OpenLoopRun(params=args.params, road=args.road, omega0_radps=args.omega0,
                          brake_duty=duty, brake_torque_nm=args.brake_torque,
                          duration_s=args.open_loop_duration, duty_clamp=args.duty_clamp)
        rows = simulate(run)
        try:
            write_csv(args.csv, rows)
        except OSError as exc:
            print(f"rig-sim: cannot write {args.csv}: {exc.strerror}", file=sys.stderr)
            return EXIT_FAILURE
        print(f"wrote {len(rows)} rows to {args.csv}")
        return EXIT_OK
    if args.command == "roads":
        return _print_roads(args.speeds)
    if args.command == "fit":
        from .fit_command import fit_command
        return fit_command(args)
    raise AssertionError(args.command)  # argparse allows only the commands above


def _print_roads(speeds: list[float]) -> int:
    for name, curve in ROADS.items():
        slip, mu = peak(curve, 0.0)
        table = ", ".join(f"{v:g}: {s:.4f}" for v, s in reference_table(curve, tuple(speeds)))
        print(f"{name:24s} peak mu {mu:.4f} at slip {slip:.4f}  reference by speed [m/s]: {table}")
    return EXIT_OK


def _run_emulator(args: argparse.Namespace) -> int:
    from .emulator import Emulator  # the bus stack only where it is used

    try:
        cfg = emulator_config(args)
    except ConfigError as exc:
        print(f"rig-sim: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if (args.rerun_recording_id or args.rerun_url) and not (args.rerun_recording_id and args.out):
        print("rig-sim: --rerun-recording-id needs --out (truth.rrd goes there), and --rerun-url needs both",
              file=sys.stderr)
        return EXIT_USAGE
    if args.fifo and cfg.clock == "lockstep":
        # No deadline to keep: at FIFO, an emulator answering as fast as a loop asks would
        # only hold a core from everything else on the machine.
        print(f"rig-sim: --fifo {args.fifo} needs --clock realtime; a lockstep emulator runs at normal priority",
              file=sys.stderr)
        return EXIT_USAGE
    if args.rerun_recording_id:
        try:
            Path(args.out).mkdir(parents=True, exist_ok=True)  # truth.rrd is written from the start
        except OSError as exc:
            print(f"rig-sim: cannot create the --out folder {args.out}: {exc.strerror}", file=sys.stderr)
            return EXIT_USAGE
    try:
        rt = RealtimeConfig(sched_fifo_priority=args.fifo, cpu=args.cpu, freeze_gc=False, timer_slack_ns=None,
                            cpu_dma_latency_us=None)
    except ValueError as exc:
        print(f"rig-sim: {exc}", file=sys.stderr)
        return EXIT_USAGE
    live = None
    if args.rerun_recording_id:
        from .live_truth import LiveTruth, LiveTruthUnavailable
        from .plant import load_plant
        try:
            live = LiveTruth(args.rerun_recording_id, Path(args.out) / TRUTH_RRD, args.rerun_url,
                             load_plant(cfg.rig.params).params.wheel_radius_m)
        except LiveTruthUnavailable as exc:
            print(f"rig-sim: {exc}", file=sys.stderr)
            return EXIT_FAILURE
    from .firmware_c import FirmwareUnavailable
    try:
        return Emulator(cfg, Path(args.out) if args.out else None, args.duration,
                        parent_pid=os.getppid() if args.stop_with_parent else None, live=live,
                        realtime=rt).run()
    except FirmwareUnavailable as exc:
        if live is not None:
            live.close()
        print(f"rig-sim: {exc}; --firmware python runs its Python twin", file=sys.stderr)
        return EXIT_FAILURE
    except BusUnavailable as exc:
        if live is not None:
            live.close()
        print(f"rig-sim: {exc}", file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
