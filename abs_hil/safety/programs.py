"""What the rig is asked in each phase of an identification experiment (`abs-hil identify`):
drive duties while spinning up, brake duties while braking, or a coast with the brake
released. Pure and deterministic (no clock, no I/O): ControlCycle runs a program where
the ABS experiment runs the slip controller, so `abs-hil replay` reproduces it too.

Every program stays inside the firmware's state machine (the DBC): the drive only in
SPIN_UP, which the firmware ends at its spin-up threshold, far below the overspeed trip;
the brake only in BRAKING, which it ends at the minimum speed with a full brake. A slip
guard releases the brake when the wheel starts to lock (the experiment goes on once it
has spun back up), and the supervisor fails a wheel that stays locked anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_protocol.identification import EXPERIMENTS

GUARD_SLIP = 0.30         # above it the brake is released (steps, PRBS, the stop) ...
RESUME_SLIP = 0.05        # ... until the wheel has spun back up below this
RAMP_END_SLIP = 0.90      # a ramp goes on past the peak (0.19) until the wheel all but locks, then
# releases: the wheel spins back through the whole slip range, where rig-sim fit takes
# its points of the curve (rig_sim/torque_points.py); a bounded lock of a few ms
COAST = None              # brake_duty's answer for "release the brake and coast"


@dataclass(frozen=True)
class ProgramSpec:
    name: str
    identifies: str               # for --help and the plan
    descents: int                 # spin-ups and descents in one run
    expected_s: float             # one run on the emulator's maker plant (tests/test_identify.py pins it)
    drive_steps: tuple[tuple[float, float], ...] = ()  # (duty, seconds) while spinning up, then full duty
    brake: str = "hold"           # hold | steps | prbs | ramps | coast
    levels: tuple[float, ...] = (0.50,)  # duties for hold (the first), steps and prbs (low, high)
    hold_s: float = 0.25          # one step's or one PRBS bit's length
    ramp_from: float = 0.38
    ramp_per_s: float = 0.30

    @property
    def time_limit_s(self) -> float:
        """The run's own max duration: twice the emulator's, so a rig up to 2x slower still ends."""
        return 2.0 * self.expected_s + 10.0

    def plan_line(self) -> str:
        drive = ", ".join(f"{d:.2f} for {s:g} s" for d, s in self.drive_steps)
        drive = f"drive {drive}, then full to the spin-up speed" if drive else "drive full to the spin-up speed"
        levels = self.levels
        if self.brake == "coast":
            brake = "brake released: coast to standstill"
        elif self.brake == "hold":
            brake = f"brake {levels[0]:.2f} to the minimum speed"
        elif self.brake == "steps":
            brake = f"brake steps {min(levels):.2f}-{max(levels):.2f} every {self.hold_s:g} s"
        elif self.brake == "prbs":
            brake = f"brake PRBS {levels[0]:.2f}/{levels[1]:.2f}, bit {self.hold_s * 1000:.0f} ms"
        else:
            brake = (f"brake ramps from {self.ramp_from:.2f} at {self.ramp_per_s:g}/s to slip {RAMP_END_SLIP:g}, "
                     "repeated")
        return (f"{self.name:12s} {self.descents} x ({drive}; {brake})  ~{self.expected_s:.0f} s, "
                f"limit {self.time_limit_s:.0f} s")


_STEPS = (0.40, 0.46, 0.42, 0.52, 0.44, 0.50, 0.38, 0.54, 0.48, 0.43, 0.56, 0.45)
PROGRAMS: dict[str, ProgramSpec] = {p.name: p for p in (
    ProgramSpec("coast_down", "the wheels' viscous and static friction against their inertias", 1, 69.0,
                brake="coast"),
    ProgramSpec("spin_up", "the drive motor's stall torque and no-load speed", 1, 15.0,
                drive_steps=((0.4, 3.0), (0.6, 2.0), (0.8, 1.5))),
    ProgramSpec("brake_steps", "the brake map's gain, offset and dead zone", 2, 25.5, brake="steps",
                levels=_STEPS),
    ProgramSpec("brake_prbs", "the brake's lag", 2, 23.5, brake="prbs", levels=(0.44, 0.53), hold_s=0.025),
    ProgramSpec("brake_ramps", "points of the friction curve mu(slip), to past its peak", 2, 20.0, brake="ramps"),
    ProgramSpec("validation", "nothing: held out, the fit's figure is computed on it", 1, 12.0, brake="steps",
                levels=(0.47, 0.41, 0.55, 0.44, 0.51, 0.49), hold_s=0.4),
)}
assert tuple(PROGRAMS) == EXPERIMENTS  # one list of names, firmware_protocol/identification.py's


class Program:
    """One run's program; its state is the slip guard's and the ramp's."""

    def __init__(self, spec: ProgramSpec):
        self.spec = spec
        self._released = False
        self._ramp_start_s = 0.0
        self._descent = -1
        self._bits: tuple[int, ...] = ()

    def drive_duty(self, spin_up_s: float, full: float) -> float:
        """Drive duty spin_up_s into SPIN_UP; `full` once the steps are done."""
        t = spin_up_s
        for duty, seconds in self.spec.drive_steps:
            if t < seconds:
                return duty
            t -= seconds
        return full

    def brake_duty(self, braking_s: float, slip: float, descent: int) -> float | None:
        """Brake duty braking_s into BRAKING of descent `descent` (0, 1, ...); COAST to release."""
        spec = self.spec
        if spec.brake == "coast":
            return COAST
        if descent != self._descent:
            self._descent, self._released, self._ramp_start_s = descent, False, 0.0
            self._bits = prbs_bits(seed=descent + 1)
        guard = RAMP_END_SLIP if spec.brake == "ramps" else GUARD_SLIP
        if self._released and slip < RESUME_SLIP:
            self._released = False
            self._ramp_start_s = braking_s
        elif not self._released and slip > guard:
            self._released = True
        if self._released:
            return 0.0
        if spec.brake == "hold":
            return spec.levels[0]
        if spec.brake == "ramps":
            return min(spec.ramp_from + spec.ramp_per_s * (braking_s - self._ramp_start_s), 1.0)
        n = int(braking_s / spec.hold_s)
        if spec.brake == "steps":
            return spec.levels[(n + 5 * descent) % len(spec.levels)]
        return spec.levels[self._bits[n % len(self._bits)]]


def prbs_bits(seed: int = 1) -> tuple[int, ...]:
    """One period of a maximum-length 7-bit LFSR sequence (x^7 + x^6 + 1: 127 bits) from `seed`."""
    state, bits = (seed % 127) + 1, []
    for _ in range(127):
        bits.append(state & 1)
        state = ((state << 1) | (((state >> 6) ^ (state >> 5)) & 1)) & 0x7F
    return tuple(bits)
