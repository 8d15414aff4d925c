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
    t_s: float
    cycle: int                   # CycleCounter of the command in force (-1: none yet)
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
    reply_latency_us: float      # command received (kernel stamp) to reply sent, of the reply since the last row
    cpu_s: float                 # the emulator's user+system CPU time so far (realtime; else nan)


# Each field's own name, read as an attribute: TRUTH_COLUMN.state == "state".
TRUTH_COLUMN: Any = TruthRow._make(TruthRow._fields)
