"""A HIL run's folder read back whole and checked: what an export (abs_hil/export/formats.py)
reads, refused in one line naming the file when a file its kind always writes is
missing, truncated or corrupt.

Every run writes summary.json, config.yaml, trace.csv and can.log; one against the
emulator (`emulator.start` in its config) writes truth.csv too; run.json gives the loop's
t0 (a folder from before it existed falls back to the first frame's stamp).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from abs_hil.config import HilConfig, load_run_config
from abs_hil.records.columns import HIL_TEXT_COLUMNS, TRUTH_TEXT_COLUMNS
from abs_hil.records.rows import HilRow
from firmware_protocol.run_files import CAN_LOG, RUN_CONFIG, RUN_RECORD, SUMMARY, TELEMETRY_JSON, TRACE_CSV, TRUTH_CSV
from firmware_protocol.truth import TruthRow
from firmware_protocol.yamlconfig import ConfigError


class UnreadableRunFolder(ValueError):
    """A run folder that cannot be read whole; the message names the file."""


@dataclass(frozen=True)
class Frames:
    """can.log as columns: one entry per frame, in the file's order."""

    t_unix_s: np.ndarray     # float64, the stamp candump wrote
    frame_id: np.ndarray     # uint32
    is_extended: np.ndarray  # bool
    dlc: np.ndarray          # uint8
    data: np.ndarray         # uint8, (n, 8), zero beyond the dlc
    is_rx: np.ndarray        # bool: received (R) or sent (T) by the controller
    channel: str

    def __len__(self) -> int:
        return len(self.t_unix_s)


@dataclass(frozen=True)
class RunFolder:
    path: Path
    summary: dict
    config: HilConfig
    config_text: str
    record: dict | None       # run.json, when the run wrote one
    trace: dict[str, np.ndarray]
    truth: dict[str, np.ndarray] | None
    frames: Frames

    @property
    def t0_unix_s(self) -> float:
        """The loop's t0 (cycle 0's send time), the time base of trace.csv's t_s."""
        if self.record is not None and self.record.get("loop", {}).get("t0_unix_s"):
            return float(self.record["loop"]["t0_unix_s"])
        return float(self.frames.t_unix_s[0]) if len(self.frames) else 0.0


def read_run_folder(path: Path) -> RunFolder:
    """The whole folder, checked; UnreadableRunFolder names the first file that is not right."""
    if not path.is_dir():
        raise UnreadableRunFolder(f"{path}: not a folder")
    summary = _json(path / SUMMARY)
    if "fidelity" in summary and not (path / CAN_LOG).exists():
        raise UnreadableRunFolder(f"{path}: a SIL run's folder (abs-hil simulate), which has no frames; this takes a "
                             "HIL run's (abs-hil run, or simulate --experiment)")
    config_text = _required(path / RUN_CONFIG).read_text()
    try:
        config = load_run_config(path)
    except (ConfigError, yaml.YAMLError, ValueError, TypeError) as exc:
        raise UnreadableRunFolder(f"{path / RUN_CONFIG}: {_first_line(exc)}") from None
    record = _json(path / RUN_RECORD) if (path / RUN_RECORD).exists() else None
    trace = _table(path / TRACE_CSV, HilRow._fields, HIL_TEXT_COLUMNS)
    truth = _table(path / TRUTH_CSV, TruthRow._fields, TRUTH_TEXT_COLUMNS) if config.emulator.start else None
    return RunFolder(path, summary, config, config_text, record, trace, truth, _frames(path / CAN_LOG))


def read_json(path: Path) -> dict:
    """A run folder's JSON file, checked: UnreadableRunFolder when it is missing, truncated or
    not an object."""
    return _json(path)


def read_summary(run_dir: Path) -> dict | None:
    """summary.json, checked, or None for a folder without one (a run that did not start)."""
    return _json(run_dir / SUMMARY) if (run_dir / SUMMARY).exists() else None


def read_telemetry(run_dir: Path) -> dict:
    """The logger's counts (telemetry.json), or why there are none."""
    path = run_dir / TELEMETRY_JSON
    return _json(path) if path.exists() else {"error": "the logger wrote no statistics"}


def _required(path: Path) -> Path:
    if not path.is_file():
        raise UnreadableRunFolder(f"{path}: missing (every HIL run writes it)")
    return path


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def _json(path: Path) -> dict:
    try:
        data = json.loads(_required(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UnreadableRunFolder(f"{path}: truncated or corrupt JSON ({_first_line(exc)})") from None
    if not isinstance(data, dict):
        raise UnreadableRunFolder(f"{path}: not a JSON object")
    return data


def _table(path: Path, fields: tuple[str, ...], text_columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """A trace CSV whose header is `fields`, every row whole, numbers where numbers belong."""
    from abs_hil.records.trace import read_csv
    raw = _required(path).read_bytes()
    if raw and not raw.endswith(b"\n"):
        raise UnreadableRunFolder(f"{path}: truncated (its last line is not whole)")
    try:
        table = read_csv(path)
    except Exception as exc:  # Arrow's CSV errors have no common public base
        raise UnreadableRunFolder(f"{path}: truncated or corrupt CSV ({_first_line(exc)})") from None
    if tuple(table) != fields:
        raise UnreadableRunFolder(f"{path}: its columns are not those of this version's {len(fields)} "
                             f"({', '.join(fields[:4])}, ...)")
    for name, column in table.items():
        if name not in text_columns and column.dtype.kind not in "fiu":
            raise UnreadableRunFolder(f"{path}: column {name} holds text where a number belongs")
    if not len(table[fields[0]]):
        raise UnreadableRunFolder(f"{path}: no rows")
    return table


def _frames(path: Path) -> Frames:
    """can.log through python-can's own candump reader; a line it cannot read is refused."""
    import can
    raw = _required(path).read_bytes()
    lines = raw.count(b"\n")
    if raw and not raw.endswith(b"\n"):
        raise UnreadableRunFolder(f"{path}: truncated (its last line is not whole)")
    try:
        messages = list(can.CanutilsLogReader(str(path)))
    except Exception as exc:  # python-can raises plain ValueError/IndexError on a bad line
        raise UnreadableRunFolder(f"{path}: corrupt candump line ({_first_line(exc)})") from None
    if len(messages) != lines:
        raise UnreadableRunFolder(f"{path}: {lines - len(messages)} of {lines} lines are not candump frames")
    n = len(messages)
    data = np.zeros((n, 8), dtype=np.uint8)
    for i, msg in enumerate(messages):
        data[i, :len(msg.data)] = msg.data
    channel: Any = messages[0].channel if messages else "can0"
    return Frames(t_unix_s=np.array([m.timestamp for m in messages], dtype=np.float64),
                  frame_id=np.array([m.arbitration_id for m in messages], dtype=np.uint32),
                  is_extended=np.array([m.is_extended_id for m in messages], dtype=bool),
                  dlc=np.array([m.dlc for m in messages], dtype=np.uint8), data=data,
                  is_rx=np.array([m.is_rx for m in messages], dtype=bool), channel=str(channel))
