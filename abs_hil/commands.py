"""The `abs-hil run`, `replay` and `bench` commands: arguments in, exit code out."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable
from pathlib import Path

from firmware_protocol.bus import BusUnavailable
from firmware_protocol.files import write_text_atomic
from firmware_protocol.realtime import RealtimeSetupError
from firmware_protocol.yamlconfig import ConfigError

from . import hil, plugins
from .arming import ArmRefused, Clearance, clear
from .config import RUN_CONFIG, HilConfig
from .config import load as load_config
from .emulator_child import EmulatorConfigError
from .exitcodes import EXIT_EXPECTATIONS, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK, EXIT_UNAVAILABLE, EXIT_USAGE
from .junit import Case, cases_of_folders, cases_of_run, write_junit
from .rerun_options import RerunOptions, web_viewer_url
from .runs import default_run_dir, with_controller_mode
from .summary import format_hil_summary
from .telemetry import TelemetryUnavailable
from .verdict import failed_text, missed_expectations


def resolve(args: argparse.Namespace, adjust: Callable[[HilConfig], HilConfig] | None = None) -> Clearance:
    """The command's effective config through the arm gate: the file (or the built-in
    config), --clock and --controller where the command has them, then the command's own
    `adjust`ments. Raises ConfigError or ArmRefused; nothing has started yet."""
    config_file = getattr(args, "config", None)
    cfg = load_config(config_file, getattr(args, "set", ()))
    if getattr(args, "clock", None):
        cfg = dataclasses.replace(cfg, emulator=dataclasses.replace(cfg.emulator, clock=args.clock))
    cfg = with_controller_mode(cfg, getattr(args, "controller", None))
    if adjust is not None:
        cfg = adjust(cfg)
    source = (config_file or "the built-in config") + (" with --set" if getattr(args, "set", None) else "")
    check_emulator = plugins.find("emulator_config")  # rig-sim's schema, without importing it
    if cfg.emulator.start and check_emulator is not None:
        check_emulator(cfg, source)
    return clear(cfg, getattr(args, "arm", False), source)


def _resolved(command: str, args: argparse.Namespace,
              adjust: Callable[[HilConfig], HilConfig] | None = None) -> Clearance | int:
    """resolve(), or the exit code after its one-line refusal."""
    try:
        return resolve(args, adjust)
    except (ConfigError, ArmRefused) as exc:
        print(f"abs-hil {command}: {exc}", file=sys.stderr)
        return EXIT_USAGE


def run(args: argparse.Namespace) -> int:
    clearance = _resolved("run", args, _quiet if args.quiet else None)
    if isinstance(clearance, int):
        return clearance
    out = Path(args.out) if args.out else default_run_dir("run")
    code = _run(clearance, out, rerun_options(args))
    if args.junit:
        summary_path = out / "summary.json"
        cases = (cases_of_run(out.name, json.loads(summary_path.read_text())) if summary_path.exists()
                 else [Case(out.name, "run", f"the run did not start (exit {code})")])
        write_junit(Path(args.junit), "abs-hil run", cases)
    return code


def _quiet(cfg: HilConfig) -> HilConfig:
    return dataclasses.replace(cfg, status_line=False)


def rerun_options(args: argparse.Namespace) -> RerunOptions:
    return RerunOptions(mode=args.rerun, url=args.rerun_url)


def _run(clearance: Clearance, out: Path, rerun: RerunOptions) -> int:
    try:
        code = hil.run(clearance, out, rerun=rerun)
    except START_FAILURES as exc:
        return _start_failed("run", exc)
    summary = json.loads((out / "summary.json").read_text())
    print(format_hil_summary(summary))
    print(f"run folder: {out}")
    if "trace_missing" in summary:  # the run itself went on, but its record did not: never silent
        print(f"abs-hil run: {summary['trace_missing']}", file=sys.stderr)
    if code == EXIT_EXPECTATIONS:
        print(f"abs-hil run: {failed_text(summary['verdict'])}", file=sys.stderr)
    elif code:
        print(f"abs-hil run: {summary['result']}", file=sys.stderr)
    return code


START_FAILURES = (BusUnavailable, RealtimeSetupError, TelemetryUnavailable, hil.RunFolderError,
                  EmulatorConfigError)


def _start_failed(command: str, exc: Exception) -> int:
    """A run that could not start: one line, and the exit code the help text names."""
    if isinstance(exc, hil.RunFolderError):
        print(f"abs-hil {command}: {exc}; check --out", file=sys.stderr)
        return EXIT_USAGE
    if isinstance(exc, EmulatorConfigError):
        print(f"abs-hil {command}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"abs-hil {command}: {exc}", file=sys.stderr)
    return EXIT_UNAVAILABLE


def replay(args: argparse.Namespace) -> int:
    from .replay import replay_run
    try:
        report = replay_run(Path(args.run_dir))
    except (OSError, ConfigError, ValueError) as exc:
        print(f"abs-hil replay: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(report.text)
    return EXIT_OK if report.ok else EXIT_FAULT


def summarize(args: argparse.Namespace) -> int:
    from firmware_protocol.files import write_text_atomic

    from .summary import RUN_RECORD, SUMMARY, summary_text
    from .summary import summarize as summarize_run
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


def export(args: argparse.Namespace) -> int:
    from .export import ExportUnavailable
    from .export import export as export_run
    from .export_mat import MatTooLarge
    from .run_folder import RunFolderError
    try:
        out = export_run(Path(args.run_dir), args.to, Path(args.out) if args.out else None, args.force)
    except (RunFolderError, MatTooLarge) as exc:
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


def report(args: argparse.Namespace) -> int:
    from .report import write_report
    from .run_folder import RunFolderError
    try:
        out = write_report(Path(args.run_dir), Path(args.out) if args.out else None)
    except (RunFolderError, OSError, json.JSONDecodeError, KeyError) as exc:
        print(f"abs-hil report: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(out)
    return EXIT_OK


def bench(args: argparse.Namespace) -> int:
    """The default experiment --runs times in a row; its report is the benchmark."""
    from .loop_bench import bench_config, format_report, run_bench
    clearance = _resolved("bench", args, lambda cfg: bench_config(cfg, args.fifo, args.cpu, args.emulator_cpu,
                                                                  args.emulator_fifo))
    if isinstance(clearance, int):
        return clearance
    out = Path(args.out) if args.out else default_run_dir("bench")
    try:
        report = run_bench(args.runs, out, clearance, args.hog, args.floor_cycles, rerun_options(args))
    except START_FAILURES as exc:
        return _start_failed("bench", exc)
    return _series_result("bench", out, report, format_report(report), args.junit)


def _series_result(command: str, out: Path, report: dict, text: str, junit: str | None) -> int:
    """A bench's or a soak's end: its JSON and its text, and the exit code from its runs."""
    write_text_atomic(out / f"{command}.json", json.dumps(report, indent=2) + "\n")
    print(text)
    print(f"{command} folder: {out}")
    if junit:
        write_junit(Path(junit), f"abs-hil {command}", cases_of_folders(out))
    if report["interrupted"]:
        return EXIT_INTERRUPTED
    if report["stopped"] != report["runs"]:
        return EXIT_FAULT
    unmet = [p.parent.name for p in sorted(out.glob("*/summary.json"))
             if missed_expectations(json.loads(p.read_text()))]
    if unmet:
        print(f"abs-hil {command}: {len(unmet)} runs failed their expectations: {', '.join(unmet[:5])}",
              file=sys.stderr)
        return EXIT_EXPECTATIONS
    return EXIT_OK


def soak(args: argparse.Namespace) -> int:
    """The experiment back to back for --minutes; the resource report is the result."""
    from .soak import format_report, run_soak
    if not args.minutes > 0:
        print(f"abs-hil soak: --minutes {args.minutes:g}: must be more than 0", file=sys.stderr)
        return EXIT_USAGE
    clearance = _resolved("soak", args, _quiet)  # before the sampler or any run starts
    if isinstance(clearance, int):
        return clearance
    out = Path(args.out) if args.out else default_run_dir("soak")
    try:
        report = run_soak(args.minutes, out, clearance, rerun_options(args))
    except START_FAILURES as exc:
        return _start_failed("soak", exc)
    return _series_result("soak", out, report, format_report(report), args.junit)


def show(args: argparse.Namespace) -> int:
    from .dashboard import rerun_cli
    rrd = Path(args.run_dir) / "run.rrd"
    if not rrd.exists():
        print(f"abs-hil show: {rrd} not found (runs record it unless --rerun off)", file=sys.stderr)
        return EXIT_USAGE
    viewer_binary = rerun_cli()
    if viewer_binary is None:
        print("abs-hil show: no rerun viewer binary in this environment (rerun-sdk installs one)", file=sys.stderr)
        return EXIT_UNAVAILABLE
    truth = rrd.with_name("truth.rrd")  # there only if the end-of-run merge failed: opened alongside
    cmd = [viewer_binary, str(rrd), *([str(truth)] if truth.exists() else [])]
    if args.web:
        cmd += ["--serve-web", "--bind", "127.0.0.1", "--port", str(args.grpc_port),
                "--web-viewer-port", str(args.web_port)]
        print(f"web viewer: {web_viewer_url(args.web_port, args.grpc_port)} (Ctrl-C to stop)", flush=True)
    import signal
    import subprocess
    viewer = subprocess.Popen(cmd)
    # Whatever stops us (Ctrl-C, SIGTERM from a test) stops the viewer too.
    signal.signal(signal.SIGTERM, lambda *_: viewer.terminate())
    try:
        return viewer.wait()
    except KeyboardInterrupt:
        viewer.terminate()
        return viewer.wait()
