"""Absurd sensor values reaching the controller: guarded, never sent to the brake; and the
real rig's limits (duty clamp, overspeed) enforced by the controller itself."""

import math

from abs_hil.config import HilConfig, load
from abs_hil.cycle import ControlCycle
from abs_hil.supervisor import FaultKind, Phase
from firmware_protocol.codec import RIG_STATUS, WHEEL_ENCODERS, E2ESender
from firmware_protocol.frames import FirmwareState, Request, RigStatus, WheelEncoders

from helpers import ROOT, record_fault


class ScriptedRig:
    """Real frames (encoded, E2E-protected) from a scripted rig, fed to the real ControlCycle."""

    def __init__(self, config: HilConfig | None = None):
        self.cycle = ControlCycle(config or HilConfig())
        self.replies = E2ESender(WHEEL_ENCODERS)
        self.status = E2ESender(RIG_STATUS)
        self.k = 0
        self.commands = []

    def step(self, wheel_count, road_count, state=FirmwareState.BRAKING):
        c = self.cycle
        c.begin(self.k)
        if self.k % 10 == 0:
            c.on_frame(RIG_STATUS.frame_id, self.status.encode(RigStatus(state, 0, 0, 0, 0, 0, 0.0, 0.0, self.k)))
        c.on_frame(WHEEL_ENCODERS.frame_id, self.replies.encode(WheelEncoders(
            self.k % 4096, wheel_count % 16384, road_count % 16384, (self.k * 1000) % 4096)))
        self.commands.append(c.compute())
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
    assert first_safe(rig) == jump_at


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
    rig.cycle.controller.net.f = [float("nan")] * 9  # corrupted weights
    for _ in range(20):
        brake_step(rig)
    assert rig.cycle.supervisor.phase is Phase.FAULT
    assert all(math.isfinite(cmd.brake_duty) for cmd in rig.commands)
    record_fault("input", "NaN weights in the network mid-brake", "never sent to the brake: fault, safe command",
                 f"FAULT ({rig.cycle.supervisor.fault.detail.split(',')[0]}); every duty sent finite")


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
