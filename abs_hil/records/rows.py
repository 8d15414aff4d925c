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

# tau_brake: the torque commanded to the brake (tau within its range, after the lag compensation)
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
    k: int
    t_s: float
    phase: Phase
    fw_state: int                # FirmwareState, -1 before the first RigStatus
    request: Request
    reply: bool                  # this cycle's WheelEncoders arrived in time
    wheel_count: int             # -1 without a reply
    road_count: int
    road_speed_mps: float        # the estimator's
    wheel_speed_mps: float
    slip_est: float
    slip_ref: float
    brake_duty: float
    drive_duty: float
    lateness_us: float
    rtt_us: float                # -1 without a reply
    compute_us: float
    late_cycles: int
    missed_cycles: int
    bad_frames: int
    late_frame: bool             # the cycle's last frame, a reply, was read after the deadline and not used
    stop_signal: int             # the stop signal this cycle began with (0: none), as ControlCycle.begin had it
    cpu_s: float                 # the loop process's user+system CPU time so far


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
