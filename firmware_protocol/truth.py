"""The emulator's truth.csv: what the rig really did, one row per firmware tick.

The schema both sides agree on, beside the DBC: rig-sim writes it (rig_sim/truth.py) and
the controller's summary reads it (abs_hil/analysis/summary.py) by these names, through
`TRUTH_COLUMN`, so a renamed field fails where it is read. `state` is written as the
`FirmwareState` name, `road` as the name of the friction curve; every other field is a
number. A real rig has no such file.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from .frames import FirmwareState


class TruthRow(NamedTuple):
    """One firmware tick; each field's unit and meaning are in TRUTH_COLUMNS."""

    t_s: float
    cycle: int
    state: FirmwareState
    road: int                    # the friction curve's index in memory, its name in the CSV
    wheel_omega_radps: float
    road_omega_radps: float
    slip: float
    brake_torque_nm: float
    brake_duty: float
    drive_duty: float
    road_speed_mps: float
    road_distance_m: float
    reply_latency_us: float
    cpu_s: float


class Column(NamedTuple):
    """A trace column: its unit ("" for a text column, "1" for a ratio) and what it holds,
    as the exports carry them (MF4 channel units and comments, MAT units, parquet metadata)."""

    unit: str
    text: str


TRUTH_COLUMNS: dict[str, Column] = {
    "t_s": Column("s", "firmware time since the emulator started"),
    "cycle": Column("cycles", "CycleCounter of the command in force (-1: none yet)"),
    "state": Column("", "firmware state"),
    "road": Column("", "friction curve in force"),
    "wheel_omega_radps": Column("rad/s", "braked wheel's angular speed"),
    "road_omega_radps": Column("rad/s", "road wheel's angular speed"),
    "slip": Column("1", "true slip"),
    "brake_torque_nm": Column("N m", "brake torque on the wheel"),
    "brake_duty": Column("1", "brake duty applied"),
    "drive_duty": Column("1", "drive duty applied"),
    "road_speed_mps": Column("m/s", "road speed"),
    "road_distance_m": Column("m", "distance the road surface travelled"),
    "reply_latency_us": Column("us", "command received (kernel stamp) to reply sent, of the reply since the last tick"),
    "cpu_s": Column("s", "the emulator's user+system CPU time so far (nan in lockstep)"),
}
assert tuple(TRUTH_COLUMNS) == TruthRow._fields, "TRUTH_COLUMNS out of step with TruthRow"


# Each field's own name, read as an attribute: TRUTH_COLUMN.state == "state".
TRUTH_COLUMN: Any = TruthRow._make(TruthRow._fields)
