"""What each column of a run folder's traces means: its unit and a line of description,
for the exports (MF4 channel units and comments, the MAT units struct, parquet field
metadata).

Units follow from the name's suffix, the project's naming rule (`road_speed_mps`); the
descriptions are those of the row types (abs_hil/records/rows.py, firmware_protocol/truth.py).
"""

from __future__ import annotations

from abs_hil.records.rows import CONTROL_FIELDS, ENUMS, NFFC_FIELDS, HilRow
from firmware_protocol.truth import TruthRow

# Longest suffix first: "_radps" before "_s".
_UNIT_BY_SUFFIX = (("_radps", "rad/s"), ("_kgm2", "kg m^2"), ("_kmh", "km/h"), ("_mps", "m/s"), ("_nms", "N m s"),
                   ("_nm", "N m"), ("_us", "us"), ("_ms", "ms"), ("_rad", "rad"), ("_m", "m"), ("_s", "s"))
# Columns whose unit the name does not carry.
_UNIT_BY_NAME = {"e": "1", "e_dot": "1/s", "tau_c": "N m", "tau_n": "N m", "tau": "N m", "tau_brake": "N m",
                 "slip": "1", "slip_est": "1", "slip_ref": "1", "slip_true": "1", "brake_duty": "1", "drive_duty": "1",
                 "wheel_count": "counts", "road_count": "counts", "k": "cycles", "cycle": "cycles",
                 "late_cycles": "cycles", "missed_cycles": "cycles", "bad_frames": "frames",
                 **{f"mf_c{i}": "1" for i in range(1, 7)}, **{f"mf_sigma{i}": "1" for i in range(1, 7)},
                 **{f"f{i}{j}": "N m" for i in range(1, 4) for j in range(1, 4)}}

HIL_DESCRIPTIONS = {
    "k": "cycle index: BrakeCommand(k) leaves at t0 + k ms",
    "t_s": "cycle time since t0 (k times the period)",
    "phase": "the supervisor's phase",
    "fw_state": "the firmware state of the last RigStatus (NONE before the first)",
    "request": "the Request of this cycle's BrakeCommand",
    "reply": "1 when this cycle's WheelEncoders arrived in time",
    "wheel_count": "braked wheel's encoder count (-1 without a reply)",
    "road_count": "road wheel's encoder count (-1 without a reply)",
    "road_speed_mps": "road speed, the estimator's",
    "wheel_speed_mps": "braked wheel's rim speed, the estimator's",
    "slip_est": "slip from the estimated speeds",
    "slip_ref": "reference slip",
    "brake_duty": "brake duty commanded",
    "drive_duty": "drive duty commanded",
    "lateness_us": "wake lateness of the cycle against its schedule",
    "rtt_us": "command sent to reply received (-1 without a reply)",
    "compute_us": "the cycle's work, reply to command",
    "late_cycles": "cycles so far whose compute overran",
    "missed_cycles": "cycles so far without a usable reply",
    "bad_frames": "frames rejected so far",
    "late_frame": "1 when the cycle's last frame, a reply, was read after the deadline",
    "stop_signal": "the stop signal the cycle began with (0: none)",
    "cpu_s": "the process's user+system CPU time so far",
    "e": "slip error (slip - reference)",
    "e_dot": "slip error rate",
    "tau_c": "PD part of the brake torque (eq. 13)",
    "tau_n": "NFFC part of the brake torque (eq. 13)",
    "tau": "total brake torque command, tau_c + tau_n",
    "tau_brake": "torque commanded to the brake, within its range, after the lag compensation",
    **{f"mf_c{i}": f"centre of membership function {i} (eq. 17)" for i in range(1, 7)},
    **{f"mf_sigma{i}": f"width of membership function {i} (eq. 17)" for i in range(1, 7)},
    **{f"f{i}{j}": f"consequent weight f{i}{j} (eq. 19)" for i in range(1, 4) for j in range(1, 4)},
}
TRUTH_DESCRIPTIONS = {
    "t_s": "firmware time since the emulator started",
    "cycle": "CycleCounter of the command in force (-1: none yet)",
    "state": "firmware state",
    "road": "friction curve in force",
    "wheel_omega_radps": "braked wheel's angular speed",
    "road_omega_radps": "road wheel's angular speed",
    "slip": "true slip",
    "brake_torque_nm": "brake torque on the wheel",
    "brake_duty": "brake duty applied",
    "drive_duty": "drive duty applied",
    "road_speed_mps": "road speed",
    "road_distance_m": "distance the road surface travelled",
    "reply_latency_us": "command received (kernel stamp) to reply sent, of the reply since the last tick",
    "cpu_s": "the emulator's user+system CPU time so far (nan in lockstep)",
}
# The text columns of each trace: the enum names the CSV holds.
HIL_TEXT_COLUMNS = tuple(ENUMS)
TRUTH_TEXT_COLUMNS = ("state", "road")


def unit(column: str) -> str:
    """The column's unit ("" for a text or flag column)."""
    if column in _UNIT_BY_NAME:
        return _UNIT_BY_NAME[column]
    for suffix, name in _UNIT_BY_SUFFIX:
        if column.endswith(suffix):
            return name
    return ""


def _check_complete() -> None:
    # One description per field: a field added to a row type without one fails at import.
    for described, fields in ((HIL_DESCRIPTIONS, HilRow._fields), (TRUTH_DESCRIPTIONS, TruthRow._fields)):
        missing = set(fields) ^ set(described)
        if missing:
            raise RuntimeError(f"columns.py: descriptions out of step with the row type: {sorted(missing)}")
    assert set(CONTROL_FIELDS) | set(NFFC_FIELDS) <= set(HIL_DESCRIPTIONS)


_check_complete()
