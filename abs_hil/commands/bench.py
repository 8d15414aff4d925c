"""`abs-hil bench`: the default experiment N times against the machine's cyclictest floor."""

from __future__ import annotations

import argparse
from pathlib import Path

from abs_hil.commands.options import Commands, add_junit, add_out, add_rerun, rerun_options, whole
from abs_hil.config import EmulatorLaunch
from abs_hil.exitcodes import EXIT_EXPECTATIONS, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK
from abs_hil.records.runs import default_run_dir
from firmware_protocol.realtime import RealtimeConfig
from firmware_protocol.yamlconfig import add_set_option


def add_parser(sub: Commands) -> None:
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
    bench.add_argument("--runs", type=whole(1), default=10, metavar="N", help="experiments in a row (default 10)")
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
    bench.add_argument("--floor-cycles", type=whole(0), default=30000, metavar="N",
                       help="cyclictest cycles for the floor (default 30000 = 30 s; 0: skip)")
    add_out(bench, "bench")
    add_junit(bench)
    add_rerun(bench)
    bench.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    """The default experiment --runs times in a row; its report is the benchmark."""
    from abs_hil.commands.launch import START_FAILURES, resolved, series_result, start_failed
    from abs_hil.series.bench import bench_config, format_report, run_bench
    clearance = resolved("bench", args, lambda cfg: bench_config(cfg, args.fifo, args.cpu, args.emulator_cpu,
                                                                  args.emulator_fifo))
    if isinstance(clearance, int):
        return clearance
    out = Path(args.out) if args.out else default_run_dir("bench")
    try:
        report = run_bench(args.runs, out, clearance, args.hog, args.floor_cycles, rerun_options(args))
    except START_FAILURES as exc:
        return start_failed("bench", exc)
    return series_result("bench", out, report, format_report(report), args.junit)
