"""A run folder as one ASAM MDF 4.10 file (asammdf): what asammdf's GUI, CANape or
CANalyzer open.

- can.log as ASAM bus logging: the standard CAN_DataFrame channel group (the layout
  python-can's MF4Writer writes), with the DBC attached, so a tool decodes the frames
  through the contract's own database;
- trace.csv and truth.csv as channel groups, each column a channel with its unit and
  description (abs_hil/records/columns.py); the enum columns are integers with a value-to-text
  conversion.

Times: the header's start is the first frame's stamp or the loop's t0, whichever is
earlier; the frames and trace.csv count from it (trace.csv: t0 + t_s). truth.csv keeps the
emulator's own clock, which its group's comment says.
"""

from __future__ import annotations

import hashlib
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from abs_hil.records.columns import HIL_DESCRIPTIONS, TRUTH_DESCRIPTIONS, unit
from abs_hil.records.rows import ENUMS
from abs_hil.records.run_folder import Frames, RunFolder
from firmware_protocol.codec import DBC_PATH
from firmware_protocol.run_files import CAN_LOG, TRACE_CSV, TRUTH_CSV

# ASAM MDF bus logging, CAN data frames (the field names the standard and asammdf use).
CAN_DATA_FRAME = np.dtype([
    ("CAN_DataFrame.BusChannel", "<u1"), ("CAN_DataFrame.ID", "<u4"), ("CAN_DataFrame.IDE", "<u1"),
    ("CAN_DataFrame.DLC", "<u1"), ("CAN_DataFrame.DataLength", "<u1"), ("CAN_DataFrame.DataBytes", "(64,)u1"),
    ("CAN_DataFrame.Dir", "<u1"), ("CAN_DataFrame.EDL", "<u1"), ("CAN_DataFrame.BRS", "<u1"),
    ("CAN_DataFrame.ESI", "<u1"),
])
DIR_RX, DIR_TX = 0, 1  # CAN_DataFrame.Dir


def write_mf4(run: RunFolder, out: Path) -> None:
    from asammdf import MDF, Signal

    start = min(run.t0_unix_s, float(run.frames.t_unix_s[0])) if len(run.frames) else run.t0_unix_s
    mdf = MDF(version="4.10")
    mdf.header.start_time = datetime.fromtimestamp(start, timezone.utc)
    mdf.header.comment = f"abs-hil run {run.path.name}: {run.summary.get('result', '')}"
    mdf.append(_bus_logging(run.frames, start), comment=f"{CAN_LOG}: every frame the controller sent (Dir 1) "
               "and received (Dir 0); decode with the attached DBC")
    trace_t = run.t0_unix_s - start + run.trace["t_s"]
    mdf.append([_signal(Signal, name, values, trace_t, HIL_DESCRIPTIONS[name], _enum_texts(name, values))
                for name, values in run.trace.items()], comment=f"{TRACE_CSV}: the controller, one row per cycle")
    if run.truth is not None:
        truth_t = run.truth["t_s"]
        mdf.append([_signal(Signal, name, values, truth_t, TRUTH_DESCRIPTIONS[name], _names_in(values))
                    for name, values in run.truth.items()],
                   comment=f"{TRUTH_CSV}: the emulator, one row per firmware tick; time is the firmware's own, "
                           "from the emulator's start")
    mdf.save(out, overwrite=True, compression=2)
    mdf.close()


def _bus_logging(frames: Frames, start: float) -> object:
    from asammdf import Signal
    from asammdf.blocks.v4_blocks import SourceInformation
    from asammdf.blocks.v4_constants import BUS_TYPE_CAN, SOURCE_BUS

    samples = np.zeros(len(frames), dtype=CAN_DATA_FRAME)
    samples["CAN_DataFrame.BusChannel"] = 1
    samples["CAN_DataFrame.ID"] = frames.frame_id
    samples["CAN_DataFrame.IDE"] = frames.is_extended
    samples["CAN_DataFrame.DLC"] = frames.dlc
    samples["CAN_DataFrame.DataLength"] = frames.dlc
    samples["CAN_DataFrame.DataBytes"][:, :8] = frames.data
    samples["CAN_DataFrame.Dir"] = np.where(frames.is_rx, DIR_RX, DIR_TX)
    dbc = DBC_PATH.read_bytes()
    return Signal(name="CAN_DataFrame", samples=samples, timestamps=frames.t_unix_s - start,
                  attachment=(dbc, Path(DBC_PATH.name), hashlib.md5(dbc).digest()),
                  source=SourceInformation(source_type=SOURCE_BUS, bus_type=BUS_TYPE_CAN))


def _enum_texts(name: str, values: np.ndarray) -> dict[int, str] | None:
    """A HIL trace's enum column: its enum's values and names (abs_hil/records/rows.py ENUMS)."""
    return dict(ENUMS[name]) if name in ENUMS else None


def _names_in(values: np.ndarray) -> dict[int, str] | None:
    """A truth text column: its names numbered in sorted order."""
    return dict(enumerate(sorted(set(values.tolist())))) if values.dtype.kind in "US" else None


def _signal(signal: type, name: str, values: np.ndarray, t: np.ndarray, comment: str,
            texts: dict[int, str] | None) -> object:
    if texts is None:
        return signal(name=name, samples=values, timestamps=t, unit=unit(name), comment=comment)
    code = {text: value for value, text in texts.items()}
    conversion: dict[str, object] = {}
    for i, (value, text) in enumerate(texts.items()):
        conversion[f"val_{i}"], conversion[f"text_{i}"] = value, text
    samples = np.array([code[v] for v in values.tolist()], dtype=np.int16)
    return signal(name=name, samples=samples, timestamps=t, unit="", comment=comment, conversion=conversion)
