"""Absurd sensor values reaching the controller: guarded, never sent to the brake."""

import math

from abs_hil.config import HilConfig
from abs_hil.cycle import ControlCycle
from abs_hil.supervisor import Phase
from firmware_protocol.codec import RIG_STATUS, WHEEL_ENCODERS, E2ESender
from firmware_protocol.frames import FirmwareState, Request, RigStatus, WheelEncoders


class FakeRig:
    """Real frames (encoded, E2E-protected) from a scripted rig, fed to the real ControlCycle."""

    def __init__(self):
        self.cycle = ControlCycle(HilConfig())
        self.replies = E2ESender(WHEEL_ENCODERS)
        self.status = E2ESender(RIG_STATUS)
        self.k = 0
        self.commands = []

    def step(self, wheel_count, road_count, state=FirmwareState.BRAKING):
        c = self.cycle
        c.begin(self.k)
        if self.k % 10 == 0:
            c.on_frame(RIG_STATUS.frame_id, self.status.encode(RigStatus(state, 0, 0, 0, 0, 0, 0.0, 0.0, 0)))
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
    rig = FakeRig()
    spin_up_to_braking(rig)
    for _ in range(300):
        brake_step(rig)
    assert rig.cycle.supervisor.phase is Phase.ABS, rig.cycle.supervisor.fault
    brake_step(rig, jump=5000)  # the road wheel 'turns' 5000 counts more in one millisecond
    for _ in range(5):
        brake_step(rig, jump=5000)
    assert rig.cycle.supervisor.phase is Phase.FAULT
    assert "overspeed" in rig.cycle.supervisor.fault
    assert all(cmd.request is Request.RELEASE and cmd.brake_duty == 0.0 for cmd in rig.commands[-5:])
    clamp = rig.cycle.brake_clamp
    assert all(math.isfinite(cmd.brake_duty) and 0.0 <= cmd.brake_duty <= clamp for cmd in rig.commands)


def test_a_standing_road_wheel_gives_zero_slip_not_a_division_by_zero():
    rig = FakeRig()
    for _ in range(200):
        rig.step(0, 0, FirmwareState.IDLE)
    assert rig.cycle.slip == 0.0
    assert all(math.isfinite(cmd.brake_duty) and cmd.brake_duty == 0.0 for cmd in rig.commands)


def test_nan_in_the_controller_never_reaches_the_brake():
    rig = FakeRig()
    spin_up_to_braking(rig)
    for _ in range(300):
        brake_step(rig)
    rig.cycle.controller.net.f = [float("nan")] * 9  # corrupted weights
    for _ in range(20):
        brake_step(rig)
    assert rig.cycle.supervisor.phase is Phase.FAULT
    assert all(math.isfinite(cmd.brake_duty) for cmd in rig.commands)
