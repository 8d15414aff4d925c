"""`abs-hil`: the controller's command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

import firmware_protocol.no_asammdf  # noqa: F401  # before python-can: see that module
from firmware_protocol.bus import HOST_LOCAL_BUS
from firmware_protocol.contract import OVERSPEED_TRIP_RPM, RIG_DUTY_CLAMP
from firmware_protocol.diagnostics import show_project_logs
from firmware_protocol.realtime import RealtimeConfig
from firmware_protocol.yamlconfig import add_set_option

from . import plugins
from .config import EmulatorLaunch
from .controller import CONTROLLER_MODES
from .exitcodes import EXIT_EXPECTATIONS, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK, EXIT_UNAVAILABLE, EXIT_USAGE
from .export import FORMATS
from .rerun_options import RERUN_MODES, VIEWER_GRPC_PORT, VIEWER_GRPC_URL, VIEWER_WEB_PORT, RerunOptions


def _add_rerun(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rerun", choices=RERUN_MODES, default=RerunOptions.mode,
                   help="live dashboard: save (default: run.rrd in the run folder), spawn (desktop viewer), "
                        "connect (to --rerun-url), serve (web viewer on 127.0.0.1, URL printed), off. "
                        "Every mode but off also writes run.rrd")
    p.add_argument("--rerun-url", default=VIEWER_GRPC_URL, metavar="URL",
                   help="viewer to connect to with --rerun connect")


Commands = argparse._SubParsersAction  # what add_subparsers returns


def _add_junit(p: argparse.ArgumentParser) -> None:
    p.add_argument("--junit", default=None, metavar="FILE",
                   help="also write the runs as JUnit XML (a test case per run and per expectation of its "
                        "expect: block) for Jenkins or GitLab")


def _add_out(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--out", default=None, metavar="DIR",
                   help=f"{what} folder (default: a new timestamped folder under runs/)")


def _add_cluster(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cluster", default=None, metavar="ADDRESS",
                   help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: a local cluster)")
    p.add_argument("--workers", type=_whole(1), default=None, metavar="N",
                   help="workers of the local cluster (default: one per core)")


def _add_arm(p: argparse.ArgumentParser) -> None:
    p.add_argument("--arm", action="store_true",
                   help="required by a config that can drive a real rig: one whose bus can reach a CAN adapter "
                        f"(anything but {HOST_LOCAL_BUS}, python-can's virtual "
                        "or a vcan device) or that sets safety.require_arm. Without it nothing is started or "
                        f"sent (exit {EXIT_USAGE}); with it the run must be realtime and within the rig's limits "
                        f"(brake duty clamp at most {RIG_DUTY_CLAMP:g}, overspeed below its {OVERSPEED_TRIP_RPM:g} rpm "
                        "trip)")


def _whole(least: int) -> Callable[[str], int]:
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


def _add_simulate(sub: Commands) -> None:
    sim = sub.add_parser(
        "simulate", help="software-in-the-loop run of the paper's simulation (no bus)",
        description="Closed loop at the 1 ms sample time against the rig physics in this "
                    "process. Writes summary.json, trace.csv and the paper's figures (PNG) "
                    "to the run folder.")
    sim.add_argument("--config", default=None,
                     help="SIL config (default configs/paper_sim.yaml; configs/rig_sim.yaml "
                          "for rig fidelity; with --experiment a HIL config, default the built-in one)")
    add_set_option(sim)
    sim.add_argument("--experiment", action="store_true",
                     help="run the rig experiment of 'abs-hil run' in one process instead: the same "
                          "loop and emulator firmware in one thread, each command handed straight "
                          "to the emulator (lockstep)")
    sim.add_argument("--controller", choices=CONTROLLER_MODES, default=None,
                     help="override the config's controller: NFFC with PD (the paper's), or a "
                          "baseline: PD alone, PID with anti-windup, the bang-bang relay")
    _add_out(sim, "run")
    sim.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    _add_rerun(sim)


def _add_run(sub: Commands) -> None:
    run = sub.add_parser(
        "run", help="the HIL run: the paper's rig experiment in a 1 ms loop over CAN",
        description="Without arguments: starts rig-sim on the host-local bus, spins the road wheel "
                    "to 70 km/h, brakes with ABS (reference stepped up mid-brake, as in the paper's "
                    "§3.2), applies full brake below 3 m/s, waits for STOPPED, stops the emulator and "
                    f"prints a summary. Exit codes: {EXIT_OK} STOPPED, {EXIT_FAULT} fault (safe command sent), "
                    f"{EXIT_USAGE} bad config or arguments, {EXIT_INTERRUPTED} interrupted by "
                    "SIGINT/SIGTERM/SIGHUP in any phase (safe command sent), "
                    f"{EXIT_UNAVAILABLE} bus or real-time setup unavailable, {EXIT_EXPECTATIONS} STOPPED but the "
                    "config's expect: block failed (its last line says which).")
    run.add_argument("--config", default=None, metavar="YAML",
                     help="HIL config (default: built-in = configs/hil.yaml; configs/vcan0.yaml for "
                          "SocketCAN vcan0, configs/rig.yaml for the real rig on can0)")
    add_set_option(run)
    run.add_argument("--clock", choices=("realtime", "lockstep"), default=None,
                     help="lockstep: the emulator advances one period per command and the loop does "
                          "not wait, so the run is deterministic")
    run.add_argument("--controller", choices=CONTROLLER_MODES, default=None,
                     help="override the controller (as for simulate)")
    _add_out(run, "run")
    _add_junit(run)
    _add_arm(run)
    run.add_argument("--quiet", action="store_true", help="no live status line")
    _add_rerun(run)


def _add_identify(sub: Commands) -> None:
    from firmware_protocol.identification import EXPERIMENTS, HELD_OUT

    from .programs import PROGRAMS
    listing = "; ".join(f"{n} ({PROGRAMS[n].identifies}, about {PROGRAMS[n].expected_s:.0f} s)" for n in EXPERIMENTS)
    total = sum(p.expected_s for p in PROGRAMS.values())
    ident = sub.add_parser(
        "identify", help="identification experiments on the rig (or the emulator), for rig-sim fit",
        description="Runs the identification experiments one after another, each an abs-hil run of its own "
                    "(DIR/NAME: trace, can.log, summary, truth when emulated) through the same arm gate, "
                    "supervisor and safe state, within the firmware's state machine: the drive only while "
                    "spinning up (the firmware switches it off at the spin-up speed, far below the overspeed "
                    "trip), the brake only while braking, full brake below the minimum speed. The plan is "
                    "printed before anything is sent; each experiment has its own time limit (twice its "
                    "expected duration), and a fault, a wheel that stays locked, a trip or a lost link ends "
                    f"it with the safe command and ends the identification. The experiments: {listing}; "
                    f"about {total / 60:.1f} min in all on the emulator. {HELD_OUT} is held out by the fit. "
                    f"Then: rig-sim fit DIR --out params.yaml. Exit codes as for run.")
    ident.add_argument("--experiments", default=None, metavar="NAME,...",
                       help=f"which, in this order (default all: {','.join(EXPERIMENTS)})")
    ident.add_argument("--config", default=None, metavar="YAML",
                       help="HIL config (default: the built-in one; configs/rig.yaml for the real rig)")
    add_set_option(ident)
    ident.add_argument("--clock", choices=("realtime", "lockstep"), default=None,
                       help="lockstep: against the emulator, as fast as the CPU allows and repeatable")
    _add_out(ident, "identification")
    _add_arm(ident)
    ident.add_argument("--quiet", action="store_true", help="no live status line")
    _add_rerun(ident)


def _add_campaign(sub: Commands) -> None:
    camp = sub.add_parser(
        "campaign", help="many SIL or lockstep-experiment runs on Dask distributed: a table and a report",
        description="Runs every run of CAMPAIGN.yaml (a grid and/or a list of overrides of one base config; "
                    "configs/campaigns/ has examples) on a local Dask cluster with one worker per core, or with "
                    "--cluster on a running scheduler. Writes each run's summary as it finishes to DIR/runs/, "
                    "then DIR/results.csv, results.parquet and report.png; run it again on the same DIR to "
                    f"finish an interrupted campaign. Exit {EXIT_OK} when every run succeeded, "
                    f"{EXIT_EXPECTATIONS} when they all ran but some failed their expectations, {EXIT_FAULT} if any "
                    f"failed, {EXIT_USAGE} for a bad campaign file, {EXIT_INTERRUPTED} when interrupted, "
                    f"{EXIT_UNAVAILABLE} when the cluster cannot be reached.")
    camp.add_argument("campaign", nargs="?", metavar="CAMPAIGN.yaml")
    add_set_option(camp, help="change one key of the campaign's base config (an experiment's keys start with "
                              "hil. or emulator., as in the file's own runs); the listed runs and the grid's axes "
                              "win over it; repeatable")
    _add_out(camp, "campaign")
    _add_junit(camp)
    _add_cluster(camp)
    camp.add_argument("--report", default=None, metavar="DIR", help="only redraw DIR/report.png from its table")
    camp.add_argument("--max-runs", type=_whole(1), default=None, metavar="N",
                      help="refuse a campaign of more runs than this, counted before anything is built (default "
                           "100000, the harness's MAX_RUNS)")
    camp.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_compare(sub: Commands) -> None:
    comp = sub.add_parser(
        "compare", help="NFFC+PD against PD, PID and the relay on the same scenarios: one table and a bar plot",
        description="Runs every controller mode on five scenarios (the HIL experiment in lockstep on the rig "
                    "curve; the SIL on the paper's three roads at rig fidelity, configs/rig_sim.yaml; a road "
                    "change mid-brake; the emulator on the manual parameters; 5 % of commands lost) through "
                    "the campaign engine, then prints the table of slip RMS error, PD share, chatter and stop "
                    "distance over the ideal stop (second half of each reference phase), and writes it to "
                    "DIR/compare.md with a bar plot DIR/compare.png. Run it again on the same DIR to finish "
                    "an interrupted one. Exit codes as for campaign.")
    _add_out(comp, "compare")
    comp.add_argument("--params", default=None, metavar="NAME|FILE",
                      help="also run the HIL and the SIL on this plant (a parameter file, what rig-sim fit "
                           "writes, or manual/maker) beside the nominal scenarios")
    _add_cluster(comp)
    comp.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_show(sub: Commands) -> None:
    show = sub.add_parser("show", help="open a finished run's recording (run.rrd) in the Rerun viewer",
                          description="Opens DIR/run.rrd in the desktop viewer, or with --web serves the web "
                                      "viewer on 127.0.0.1 and prints its URL.")
    show.add_argument("run_dir", metavar="DIR")
    show.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 instead")
    show.add_argument("--web-port", type=int, default=VIEWER_WEB_PORT,
                      help=f"web viewer port (default {VIEWER_WEB_PORT})")
    show.add_argument("--grpc-port", type=int, default=VIEWER_GRPC_PORT,
                      help=f"its gRPC port (default {VIEWER_GRPC_PORT})")


def _add_replay(sub: Commands) -> None:
    rep = sub.add_parser("replay", help="re-run a recorded run's controller offline and check its commands",
                         description="Feeds the sensor frames of DIR/can.log back through the controller "
                                     "built from DIR/config.yaml and checks that it produces the "
                                     f"recorded BrakeCommands bit for bit. Exit {EXIT_OK} when they all match.")
    rep.add_argument("run_dir", metavar="DIR")


def _add_summarize(sub: Commands) -> None:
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


def _add_export(sub: Commands) -> None:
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
                     help="where to write it (default DIR/run.mf4, run.mat, run.blf, run.asc or the folder "
                          "run.parquet)")
    exp.add_argument("--force", action="store_true", help="replace an --out that exists")


def _add_report(sub: Commands) -> None:
    rep = sub.add_parser(
        "report", help="one self-contained HTML page of a run's, a campaign's or a bench's folder",
        description="Writes DIR/report.html (or --out), which opens offline: for a HIL run the paper-style "
                    "figures (slip and its reference, speeds, PD and NFFC torque, the learnt weights, the "
                    "phases shaded), the timing against the 0.8 ms reply deadline, the verdict, the summary, "
                    "the config and the machine, date and commit of the run; for a campaign or a bench a row "
                    f"per run. Exit {EXIT_OK} written, {EXIT_USAGE} for a folder that is not one of those.")
    rep.add_argument("run_dir", metavar="DIR")
    rep.add_argument("--out", default=None, metavar="FILE", help="where to write it (default DIR/report.html)")


def _add_bench(sub: Commands) -> None:
    bench = sub.add_parser(
        "bench", help="reliability and timing of the realtime HIL: the default experiment N times",
        description="Runs the default experiment (abs-hil run: rig-sim child, logger, realtime loop) --runs "
                    "times in a row and prints how many reached STOPPED, the loop's missed cycles and wake "
                    "lateness beside the machine's own floor (cyclictest from Debian rt-tests, 1 ms interval, "
                    "the same policy, in the same bench), each process's CPU per phase (the worst run) and "
                    "the emulator's reply latency per firmware state. Writes bench.json and one run folder "
                    f"per run. Exit {EXIT_OK} when every run reached STOPPED, {EXIT_EXPECTATIONS} when they did but "
                    f"some failed their expectations, {EXIT_FAULT} otherwise, "
                    f"{EXIT_INTERRUPTED} when interrupted "
                    "(the run under way ends in order and the bench stops).")
    bench.add_argument("--runs", type=_whole(1), default=10, metavar="N", help="experiments in a row (default 10)")
    bench.add_argument("--config", default=None, metavar="YAML", help="HIL config (default: the built-in one)")
    add_set_option(bench)
    bench.add_argument("--hog", action="store_true",
                       help="keep one core busy with a CPU hog (started and stopped by the bench) throughout")
    bench.add_argument("--fifo", type=int, default=RealtimeConfig().sched_fifo_priority, metavar="PRIO",
                       help=f"SCHED_FIFO priority for the loop and for cyclictest (default "
                            f"{RealtimeConfig().sched_fifo_priority}, as abs-hil run; 0: normal scheduling)")
    bench.add_argument("--cpu", type=int, default=None, help="pin the loop to this CPU")
    bench.add_argument("--emulator-cpu", type=int, default=None, help="pin the emulator to this CPU")
    bench.add_argument("--emulator-fifo", type=int, default=EmulatorLaunch().fifo_priority, metavar="PRIO",
                       help="SCHED_FIFO priority for the emulator, best effort (default "
                            f"{EmulatorLaunch().fifo_priority}, as abs-hil run; 0: normal scheduling)")
    bench.add_argument("--floor-cycles", type=_whole(0), default=30000, metavar="N",
                       help="cyclictest cycles for the floor (default 30000 = 30 s; 0: skip)")
    _add_out(bench, "bench")
    _add_junit(bench)
    _add_rerun(bench)


def _add_soak(sub: Commands) -> None:
    soak = sub.add_parser(
        "soak", help="the experiment back to back for M minutes, watching every process's memory and files",
        description="Runs the default experiment (abs-hil run) again and again until --minutes have passed, "
                    "each in its own folder, while a sampler process records once a second the resident "
                    "memory and open file descriptors of this process and of each run's rig-sim and logger, "
                    "and the shared-memory segments (samples.csv). Prints how they grew, the telemetry rows "
                    f"and frames lost and how every run ended; writes soak.json. Exit {EXIT_OK} when every run "
                    f"reached STOPPED ({EXIT_EXPECTATIONS} if some failed their expectations), {EXIT_FAULT} otherwise, "
                    f"{EXIT_INTERRUPTED} when interrupted.")
    soak.add_argument("--minutes", type=float, default=30.0, help="how long (default 30); the last run finishes")
    soak.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                      help="realtime (default) or lockstep: the same processes without the timing")
    soak.add_argument("--config", default=None, metavar="YAML", help="HIL config (default: the built-in one)")
    add_set_option(soak)
    _add_arm(soak)
    _add_out(soak, "soak")
    _add_junit(soak)
    _add_rerun(soak)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="abs-hil",
        description="Neuro-fuzzy ABS slip controller (Topalov et al., 2011) for a two-wheel "
                    "laboratory rig.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_simulate(sub)
    _add_run(sub)
    _add_identify(sub)
    _add_campaign(sub)
    _add_compare(sub)
    _add_show(sub)
    _add_replay(sub)
    _add_summarize(sub)
    _add_export(sub)
    _add_report(sub)
    _add_bench(sub)
    _add_soak(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    show_project_logs()  # diagnostics on stderr
    args = build_parser().parse_args(argv)
    if args.command in ("simulate", "campaign", "compare"):
        return _plugin("sil" if args.command == "simulate" else args.command)(args)
    from . import commands  # the HIL stack only for the commands that use it
    if args.command == "identify":
        from .identify import identify
        return identify(args)
    return {"run": commands.run, "replay": commands.replay, "summarize": commands.summarize, "export": commands.export,
            "report": commands.report,
            "bench": commands.bench,
            "show": commands.show, "soak": commands.soak}[args.command](args)


def _plugin(name: str) -> Callable[[argparse.Namespace], int]:
    command = plugins.find(name)
    if command is None:
        print(f"abs-hil: the SIL harness is not installed (entry point abs_hil.simulators:{name}); "
              "reinstall the project with 'make venv'", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)
    return command


if __name__ == "__main__":
    sys.exit(main())
