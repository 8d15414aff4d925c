"""The controller's trace rows: each trace's CSV header is its row type's fields.

The HIL trace (`abs-hil run`, one row per cycle) and the SIL trace (`abs-hil simulate`)
share the controller's fields, their names and the phase names. Enum fields hold the
enum's value in memory and its name in the CSV (`ENUMS`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

from abs_hil.control.controller import SlipController
from abs_hil.safety.supervisor import Phase
from firmware_protocol.frames import FirmwareState, Request
from firmware_protocol.truth import Column

LATE_WAKE_US = 100.0  # a wake-up this late counts as a late cycle (the loop's late_cycles)

CONTROL_FIELDS = ("e", "e_dot", "tau_c", "tau_n", "tau", "tau_brake")
NFFC_FIELDS = (*(f"mf_c{i}" for i in range(1, 7)), *(f"mf_sigma{i}" for i in range(1, 7)),
               *(f"f{i}{j}" for i in range(1, 4) for j in range(1, 4)))
_CONTROL_OFF = (0.0,) * len(CONTROL_FIELDS)


def controller_fields(ctl: SlipController, active: bool) -> tuple:
    """CONTROL_FIELDS (0 while the controller is not braking), then NFFC_FIELDS."""
    centres, widths = ctl.net.mf_params()
    control = ((ctl.error, ctl.error_rate, ctl.tau_c, ctl.tau_n, ctl.tau, ctl.brake_torque_nm) if active
               else _CONTROL_OFF)
    return (*control, *centres, *widths, *ctl.net.f)


class _HilHead(NamedTuple):
    # each field's unit and meaning: HIL_COLUMNS
    k: int
    t_s: float
    phase: Phase
    fw_state: int
    request: Request
    reply: bool
    wheel_count: int
    road_count: int
    road_speed_mps: float
    wheel_speed_mps: float
    slip_est: float
    slip_ref: float
    brake_duty: float
    drive_duty: float
    lateness_us: float
    rtt_us: float
    compute_us: float
    late_cycles: int
    missed_cycles: int
    bad_frames: int
    late_frame: bool
    stop_signal: int
    cpu_s: float


class _SilHead(NamedTuple):
    t_s: float
    phase: str                   # Phase name: ABS or FULL_BRAKE
    road: str
    wheel_omega_radps: float
    road_omega_radps: float
    road_speed_mps: float        # what the controller saw (the estimator's at rig fidelity)
    road_speed_true_mps: float
    slip_true: float
    slip_est: float
    slip_ref: float
    brake_duty: float
    brake_torque_nm: float
    road_distance_m: float


def _row_type(name: str, head: Any) -> Any:
    # Built at import from the field lists (their one home), so a checker sees only Any.
    fields = (*head._fields, *CONTROL_FIELDS, *NFFC_FIELDS)
    return NamedTuple(name, [(f, head.__annotations__.get(f, float)) for f in fields])


HilRow: Any = _row_type("HilRow", _HilHead)
SilRow: Any = _row_type("SilRow", _SilHead)
# Each HilRow column's unit and meaning: their one home (abs_hil/records/columns.py serves them
# to the exports; tests/test_trace_rows.py checks that each counter's text names what the code counts).
HIL_COLUMNS: dict[str, Column] = {
    "k": Column("cycles", "cycle index: BrakeCommand(k) leaves at t0 + k ms"),
    "t_s": Column("s", "cycle time since t0 (k times the period)"),
    "phase": Column("", "the supervisor's phase"),
    "fw_state": Column("", "the firmware state of the last RigStatus (NONE before the first)"),
    "request": Column("", "the Request of this cycle's BrakeCommand"),
    "reply": Column("", "1 when this cycle's WheelEncoders arrived in time"),
    "wheel_count": Column("counts", "braked wheel's encoder count (-1 without a reply)"),
    "road_count": Column("counts", "road wheel's encoder count (-1 without a reply)"),
    "road_speed_mps": Column("m/s", "road speed, the estimator's"),
    "wheel_speed_mps": Column("m/s", "braked wheel's rim speed, the estimator's"),
    "slip_est": Column("1", "slip from the estimated speeds"),
    "slip_ref": Column("1", "reference slip"),
    "brake_duty": Column("1", "brake duty commanded"),
    "drive_duty": Column("1", "drive duty commanded"),
    "lateness_us": Column("us", "wake lateness of the cycle against its schedule"),
    "rtt_us": Column("us", "command sent to reply received (-1 without a reply)"),
    "compute_us": Column("us", "the cycle's work, reply to command"),
    "late_cycles": Column("cycles", f"cycles so far whose wake-up was more than {LATE_WAKE_US:g} us late"),
    "missed_cycles": Column("cycles", "deadlines so far that the clock skipped, the loop being too late for them"),
    "bad_frames": Column("frames", "frames rejected so far"),
    "late_frame": Column("", "1 when the cycle's last frame, a reply, was read after the deadline and not used"),
    "stop_signal": Column("", "the stop signal the cycle began with (0: none)"),
    "cpu_s": Column("s", "the process's user+system CPU time so far"),
    "e": Column("1", "slip error (slip - reference)"),
    "e_dot": Column("1/s", "slip error rate"),
    "tau_c": Column("N m", "PD part of the brake torque (eq. 13)"),
    "tau_n": Column("N m", "NFFC part of the brake torque (eq. 13)"),
    "tau": Column("N m", "total brake torque command, tau_c + tau_n"),
    "tau_brake": Column("N m", "torque commanded to the brake, within its range, after the lag compensation"),
    **{f"mf_c{i}": Column("1", f"centre of membership function {i} (eq. 17)") for i in range(1, 7)},
    **{f"mf_sigma{i}": Column("1", f"width of membership function {i} (eq. 17)") for i in range(1, 7)},
    **{f"f{i}{j}": Column("N m", f"consequent weight f{i}{j} (eq. 19)") for i in range(1, 4) for j in range(1, 4)},
}
assert tuple(HIL_COLUMNS) == HilRow._fields, "HIL_COLUMNS out of step with HilRow"
ENUMS = {"phase": {p.value: p.name for p in Phase},
         "fw_state": {-1: "NONE", **{s.value: s.name for s in FirmwareState}},
         "request": {r.value: r.name for r in Request}}


def status_text(row: Any) -> str:  # a HilRow
    """The live status line of a HIL run."""
    phase = ENUMS["phase"].get(int(row.phase), "?")
    fw = ENUMS["fw_state"].get(int(row.fw_state), "?")
    return (f"{phase:10s} fw {fw:10s} road {row.road_speed_mps * 3.6:6.1f} km/h  slip {row.slip_est:+.3f}"
            f"  ref {row.slip_ref:.3f}  cycle {int(row.k):7d}  late {int(row.late_cycles)}"
            f"  missed {int(row.missed_cycles)}")
