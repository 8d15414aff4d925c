"""Absurd sensor values reaching the controller: guarded, never sent to the brake; and the
real rig's limits (duty clamp, overspeed) enforced by the controller itself."""

import math

from abs_hil.config import HilConfig, load
from abs_hil.safety.cycle import ControlCycle
from abs_hil.safety.supervisor import FaultKind, Phase
from firmware_protocol.codec import RIG_STATUS, RIG_THRESHOLDS, WHEEL_ENCODERS, E2ESender
from firmware_protocol.contract import KMH, OVERSPEED_TRIP_RPM, RPM
from firmware_protocol.frames import FirmwareState, Request, RigStatus, RigThresholds, WheelEncoders

from helpers import ROOT, record_fault


def rig_limits(config: HilConfig, **changes) -> RigThresholds:
    """What a rig set up for `config` reports: its thresholds, the rig's trip, the controller's clamp."""
    r2 = config.estimator.road_radius_m
    ex = config.experiment
    limits = RigThresholds(0, ex.spin_up_speed_kmh * KMH / r2, ex.min_speed_kmh * KMH / r2, OVERSPEED_TRIP_RPM * RPM,
                           config.controller.brake.duty_clamp)
    return limits._replace(**changes)


class ScriptedRig:
    """Real frames (encoded, E2E-protected) from a scripted rig, fed to the real ControlCycle."""

    def __init__(self, config: HilConfig | None = None, limits: RigThresholds | None = None,
                 reports_limits: bool = True):
        self.cycle = ControlCycle(config or HilConfig())
        self.limits = (limits or rig_limits(self.cycle.config)) if reports_limits else None
        self.replies = E2ESender(WHEEL_ENCODERS)
        self.status = E2ESender(RIG_STATUS)
        self.thresholds = E2ESender(RIG_THRESHOLDS)
        self.k = 0
        self.commands = []

    def step(self, wheel_count, road_count, state=FirmwareState.BRAKING):
        c = self.cycle
        self.commands.append(c.begin(self.k))
        if self.k % 10 == 0:
            c.on_frame(RIG_STATUS.frame_id, self.status.encode(RigStatus(state, 0, 0, 0, 0, 0, 0.0, 0.0, self.k)))
        if self.k % 100 == 5 and self.limits is not None:
            c.on_frame(RIG_THRESHOLDS.frame_id, self.thresholds.encode(self.limits._replace(sequence=self.k // 100)))
        c.on_frame(WHEEL_ENCODERS.frame_id, self.replies.encode(WheelEncoders(
            self.k % 4096, wheel_count % 16384, road_count % 16384, (self.k * 1000) % 4096)))
        c.compute()
        self.k += 1


def spin_up_to_braking(rig, ms=3000, counts_per_ms=120):
    """IDLE, then a spin-up ramp to ~18 m/s, then the firmware reports BRAKING."""
    for _ in range(20):
        rig.step(0, 0, FirmwareState.IDLE)
    road = 0.0
    for n in range(ms):
        road += counts_per_ms * n / ms
        rig.step(int(road), int(road), FirmwareState.SPIN_UP)
    rig.road = road


def brake_step(rig, counts_per_ms=120, slip=0.1, jump=0):
    rig.road += counts_per_ms
    rig.wheel = getattr(rig, "wheel", rig.road) + counts_per_ms * (1 - slip)
    rig.step(int(rig.wheel), int(rig.road) + jump)


def test_an_encoder_jump_faults_the_run_and_only_the_safe_command_follows():
    rig = ScriptedRig()
    spin_up_to_braking(rig)
    for _ in range(300):
        brake_step(rig)
    assert rig.cycle.supervisor.phase is Phase.ABS, rig.cycle.supervisor.fault
    jump_at = len(rig.commands)
    brake_step(rig, jump=5000)  # the road wheel 'turns' 5000 counts more in one millisecond
    for _ in range(5):
        brake_step(rig, jump=5000)
    assert rig.cycle.supervisor.phase is Phase.FAULT
    assert rig.cycle.supervisor.fault.kind is FaultKind.OVERSPEED
    assert all(cmd.request is Request.RELEASE and cmd.brake_duty == 0.0 for cmd in rig.commands[-5:])
    clamp = rig.cycle.brake_clamp
    assert all(math.isfinite(cmd.brake_duty) and 0.0 <= cmd.brake_duty <= clamp for cmd in rig.commands)
    record_fault("input", "encoder jump (5000 counts in 1 ms) mid-brake", "guarded: fault, safe command",
                 f"FAULT ({rig.cycle.supervisor.fault}) in the cycle of the jump, the next command RELEASE; "
                 "every duty sent within [0, clamp]")
    assert first_safe(rig) == jump_at + 1  # the command sent in the cycle after the jump


def test_a_standing_road_wheel_gives_zero_slip_not_a_division_by_zero():
    rig = ScriptedRig()
    for _ in range(200):
        rig.step(0, 0, FirmwareState.IDLE)
    assert rig.cycle.slip == 0.0
    assert all(math.isfinite(cmd.brake_duty) and cmd.brake_duty == 0.0 for cmd in rig.commands)
    record_fault("input", "road wheel standing (zero road speed)", "slip 0, no division by zero, brake 0",
                 "slip 0.0 for 200 cycles; every duty 0")


def test_nan_in_the_controller_never_reaches_the_brake():
    rig = ScriptedRig()
    spin_up_to_braking(rig)
    for _ in range(300):
        brake_step(rig)
    corrupted_at = len(rig.commands)
    rig.cycle.controller.net.f = [float("nan")] * 9  # corrupted weights
    for _ in range(20):
        brake_step(rig)
    assert rig.cycle.supervisor.phase is Phase.FAULT and rig.cycle.fault_cycle == corrupted_at
    assert rig.cycle.supervisor.fault.kind is FaultKind.BAD_DUTY
    assert all(math.isfinite(cmd.brake_duty) for cmd in rig.commands)
    # Sent from the cycle after the one that computed the NaN: only the safe command.
    assert all(c.request is Request.RELEASE and c.brake_duty == 0 for c in rig.commands[corrupted_at + 1:])
    record_fault("input", "NaN weights in the network mid-brake", "never sent to the brake: fault, safe command",
                 f"FAULT ({rig.cycle.supervisor.fault.detail.split(',')[0]}) in the cycle that computed it; every "
                 "duty sent finite, every command after it RELEASE")


def first_safe(rig) -> int:
    return next(i for i, cmd in enumerate(rig.commands) if cmd.request is Request.RELEASE)


def test_the_controller_clamps_the_brake_duty_of_the_real_rig_itself():
    rig = ScriptedRig(load(str(ROOT / "configs/rig.yaml")))
    clamp = rig.cycle.brake_clamp
    assert clamp == 0.7
    spin_up_to_braking(rig)
    for _ in range(300):
        brake_step(rig, slip=0.0)  # no slip at all: the controller asks for all the brake it may
    duties = [cmd.brake_duty for cmd in rig.commands]
    assert rig.cycle.supervisor.phase is Phase.ABS, rig.cycle.supervisor.fault
    assert max(duties) == clamp and all(0.0 <= d <= clamp for d in duties)
    record_fault("rig", "brake duty asked above the real rig's clamp", "clamped by the controller (0.7), "
                 "as by the firmware", f"largest duty sent {max(duties):.3f} over 300 braking cycles")


def test_the_controller_trips_on_overspeed_before_the_rig_does():
    rig = ScriptedRig(load(str(ROOT / "configs/rig.yaml")))
    limit_mps = rig.cycle.config.experiment.overspeed_kmh / 3.6
    for _ in range(20):
        rig.step(0, 0, FirmwareState.IDLE)
    road, rate = 0.0, 0.0
    while rig.cycle.supervisor.phase is not Phase.FAULT and rate < 250:
        rate += 0.05  # counts per ms: the firmware keeps spinning up past every threshold
        road += rate
        rig.step(int(road), int(road), FirmwareState.SPIN_UP)
    speed_mps = rig.cycle.estimator.road_speed_mps
    assert rig.cycle.supervisor.fault.kind is FaultKind.OVERSPEED
    assert limit_mps <= speed_mps < 87.0 / 3.6  # the rig's own trip: 2344 rpm = 87 km/h
    for _ in range(5):
        rig.step(int(road), int(road), FirmwareState.SPIN_UP)
    assert all(cmd.request is Request.RELEASE and cmd.drive_duty == 0.0 for cmd in rig.commands[-5:])
    record_fault("rig", "road wheel above the controller's overspeed limit", "controller fault below the rig's "
                 "87 km/h trip, drive off", f"FAULT at {speed_mps * 3.6:.1f} km/h (limit "
                 f"{limit_mps * 3.6:.0f} km/h); then only RELEASE, drive 0")


def _until_braking_or_fault(rig: ScriptedRig) -> None:
    for _ in range(1500):
        rig.step(0, 0, FirmwareState.IDLE)
        if rig.cycle.supervisor.phase is not Phase.RESTART:
            return


def test_a_rig_whose_clamp_is_above_the_controllers_is_a_fault_before_anything_is_driven():
    cfg = load(str(ROOT / "configs/rig.yaml"))  # the controller clamps at 0.7
    lsb = RIG_THRESHOLDS.resolution["brake_duty_clamp"]
    within = ScriptedRig(cfg, rig_limits(cfg, brake_duty_clamp=0.7 + lsb / 2))  # the DBC's rounding: not judged
    _until_braking_or_fault(within)
    assert within.cycle.supervisor.phase is Phase.SPIN_UP, within.cycle.supervisor.fault
    rig = ScriptedRig(cfg, rig_limits(cfg, brake_duty_clamp=0.7 + 2 * lsb))
    _until_braking_or_fault(rig)
    fault = rig.cycle.supervisor.fault
    assert fault.kind is FaultKind.THRESHOLDS
    assert "brake duty clamp is 0.702, above the controller's 0.7" in fault.detail
    assert {c.request for c in rig.commands} <= {Request.RESET, Request.RELEASE}  # never SPIN_UP, never a brake
    record_fault("rig", "rig's reported brake clamp above the controller's", "fault before anything is driven",
                 f"THRESHOLDS fault at cycle {rig.cycle.fault_cycle} (rig 0.702 against 0.7); only RESET, then "
                 "RELEASE sent")


def test_a_rig_whose_overspeed_trip_is_at_or_below_the_controllers_limit_is_a_fault_before_anything_is_driven():
    cfg = load(str(ROOT / "configs/rig.yaml"))  # overspeed limit 80 km/h
    r2 = cfg.estimator.road_radius_m
    at_limit = rig_limits(cfg, overspeed_limit_radps=80.0 * KMH / r2)
    rig = ScriptedRig(cfg, at_limit)
    _until_braking_or_fault(rig)
    fault = rig.cycle.supervisor.fault
    assert fault.kind is FaultKind.THRESHOLDS and "overspeed trip is 80.0 km/h, at or below" in fault.detail
    assert {c.request for c in rig.commands} <= {Request.RESET, Request.RELEASE}
    above = ScriptedRig(cfg, rig_limits(cfg, overspeed_limit_radps=81.0 * KMH / r2))
    _until_braking_or_fault(above)
    assert above.cycle.supervisor.phase is Phase.SPIN_UP, above.cycle.supervisor.fault
    record_fault("rig", "rig's reported overspeed trip at the controller's limit", "fault before anything is driven",
                 f"THRESHOLDS fault at cycle {rig.cycle.fault_cycle} (trip 80.0 km/h, limit 80); only RESET, "
                 "then RELEASE sent")


def test_a_rig_that_reports_no_limits_is_never_driven():
    rig = ScriptedRig(reports_limits=False)
    _until_braking_or_fault(rig)
    fault = rig.cycle.supervisor.fault
    assert fault.kind is FaultKind.THRESHOLDS and "did not report its limits" in fault.detail
    assert 1000 < rig.cycle.fault_cycle <= 1010  # the connect timeout, 1000 cycles after it first answered
    assert {c.request for c in rig.commands} <= {Request.RESET, Request.RELEASE}
    record_fault("rig", "rig that never reports its limits (RigThresholds)", "fault within 1 s, nothing driven",
                 f"THRESHOLDS fault at cycle {rig.cycle.fault_cycle}; only RESET, then RELEASE sent")
