"""A firmware core driven at its own interface, as a board's hardware layer drives it: its
1 ms tick, its microsecond clock, its two 32-bit counters, the frames on its bus. Either
core (the C one a rig runs, or its Python twin) behind the same calls; tests read what it
sends and its state, never poke inside it."""

from __future__ import annotations

from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS, E2ESender
from firmware_protocol.contract import FirmwareLimits, counts_per_window
from firmware_protocol.frames import FirmwareState, Request
from rig_sim.config import EmulatorConfig
from rig_sim.firmware_c import CFirmwareCore
from rig_sim.firmware_core import STATE_FIELDS, FirmwareCore

CORES = {"python": FirmwareCore, "c": CFirmwareCore}
U32 = 0xFFFFFFFF


def default_limits(duty_clamp: float = 0.7) -> FirmwareLimits:
    """The emulator's default thresholds with a real rig's clamp."""
    cfg = EmulatorConfig()
    return FirmwareLimits.from_speeds(*cfg.thresholds.road_omegas_radps(0.099), duty_clamp)


class CoreRig:
    def __init__(self, core: str, limits: FirmwareLimits | None = None, t0_us: int = 0, road0: int = 0):
        self.limits = limits or default_limits()
        self.core = CORES[core](self.limits)
        self.t_us, self.wheel, self.road = t0_us, road0, road0
        self.road_per_tick = 0
        self.cycle = 0
        self.sender = E2ESender(BRAKE_COMMAND)
        self.sent: list[tuple[int, bytes]] = []  # every frame the core sent, in order
        self.out = self.core.tick(self.t_us, self.wheel, self.road)

    def speed(self, counts_per_window: float) -> None:
        """The road wheel's speed from now on, as road counts per speed window (10 ticks)."""
        self.road_per_tick = round(counts_per_window / 10)

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.t_us = (self.t_us + 1000) & U32
            self.road = (self.road + self.road_per_tick) & U32
            self.wheel = (self.wheel + self.road_per_tick) & U32
            self.out = self.core.tick(self.t_us, self.wheel, self.road)
            self.sent += self.out.frames

    def command(self, request: Request | int, brake_raw: int = 0, drive_raw: int = 0, tick: bool = True):
        """One command 0.3 ms into the next tick (the tick first); returns the core's answer."""
        if tick:
            self.tick()
        self.cycle = (self.cycle + 1) % 4096
        data = BRAKE_COMMAND.pack_raw((int(request), self.cycle, brake_raw, drive_raw, self.sender.counter, 0))
        self.sender.counter = (self.sender.counter + 1) % 15
        return self.frame(BRAKE_COMMAND.frame_id, data)

    def frame(self, frame_id: int, data: bytes | None):
        self.out = self.core.on_frame(frame_id, data, (self.t_us + 300) & U32, self.wheel, self.road)
        self.sent += self.out.frames
        return self.out

    def spin_up(self) -> None:
        """RESET, SPIN_UP at full drive, the road wheel at the spin-up speed: BRAKING."""
        self.command(Request.RESET)
        self.command(Request.SPIN_UP, drive_raw=4095)
        self.speed(self.limits.spin_up_counts + 10)
        for _ in range(20):
            self.command(Request.SPIN_UP, drive_raw=4095)
        assert self.state is FirmwareState.BRAKING, self.state

    @property
    def state(self) -> FirmwareState:
        return FirmwareState(self.out.state)

    def field(self, name: str) -> int:
        return self.core.snapshot()[STATE_FIELDS.index(name)]

    def statuses(self):
        return [RIG_STATUS.decode(d) for i, d in self.sent if i == RIG_STATUS.frame_id]


def window_counts(omega_radps: float) -> float:
    return counts_per_window(omega_radps)
