"""What the commands that start runs share: the config through the arm gate, the start-up
failures and their exit codes, and a series' end. Imported by a command's `main` only, so
that `abs-hil --help` and the SIL commands do not load the HIL stack."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable
from pathlib import Path

from abs_hil import plugins
from abs_hil.analysis.junit import cases_of_folders, write_junit
from abs_hil.analysis.verdict import missed_expectations
from abs_hil.config import HilConfig
from abs_hil.config import load as load_config
from abs_hil.exitcodes import EXIT_EXPECTATIONS, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK, EXIT_UNAVAILABLE, EXIT_USAGE
from abs_hil.records.run_folder import read_json
from abs_hil.records.runs import with_controller_mode
from abs_hil.runtime import hil
from abs_hil.runtime.emulator_child import EmulatorConfigError
from abs_hil.runtime.telemetry import TelemetryUnavailable
from abs_hil.safety.arming import ArmRefused, Clearance, clear
from firmware_protocol.bus import BusUnavailable
from firmware_protocol.files import write_text_atomic
from firmware_protocol.realtime import RealtimeSetupError
from firmware_protocol.yamlconfig import ConfigError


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


def resolved(command: str, args: argparse.Namespace,
              adjust: Callable[[HilConfig], HilConfig] | None = None) -> Clearance | int:
    """resolve(), or the exit code after its one-line refusal."""
    try:
        return resolve(args, adjust)
    except (ConfigError, ArmRefused) as exc:
        print(f"abs-hil {command}: {exc}", file=sys.stderr)
        return EXIT_USAGE


def quiet(cfg: HilConfig) -> HilConfig:
    return dataclasses.replace(cfg, status_line=False)


START_FAILURES = (BusUnavailable, RealtimeSetupError, TelemetryUnavailable, hil.UnwritableRunFolder,
                  EmulatorConfigError)


def start_failed(command: str, exc: Exception) -> int:
    """A run that could not start: one line, and the exit code the help text names."""
    if isinstance(exc, hil.UnwritableRunFolder):
        print(f"abs-hil {command}: {exc}; check --out", file=sys.stderr)
        return EXIT_USAGE
    if isinstance(exc, EmulatorConfigError):
        print(f"abs-hil {command}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"abs-hil {command}: {exc}", file=sys.stderr)
    return EXIT_UNAVAILABLE


def series_result(command: str, out: Path, report: dict, text: str, junit: str | None) -> int:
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
             if missed_expectations(read_json(p))]
    if unmet:
        print(f"abs-hil {command}: {len(unmet)} runs failed their expectations: {', '.join(unmet[:5])}",
              file=sys.stderr)
        return EXIT_EXPECTATIONS
    return EXIT_OK
