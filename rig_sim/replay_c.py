"""rig_sim/c/replay.c for rig-sim fit: a run's commands replayed through the emulator's
firmware and physics, the same arithmetic as fit.simulate's Python to the last bit
(tests/test_replay_c.py), about 50 times faster.

It is compiled on first use with the machine's C compiler (cc, or $CC) into a cache of the
user's own ($XDG_CACHE_HOME/abs-hil, else ~/.cache/abs-hil), keyed by the sources, the
flags and the compiler, and loaded with ctypes. Without a compiler, or with
RIG_SIM_REPLAY=python, the fit simulates in Python and says so: nothing else changes.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path

import numpy as np

from firmware_protocol.contract import PERIOD_S, WATCHDOG_TIMEOUT_S
from firmware_protocol.frames import BrakeCommand
from firmware_protocol.pwm import PWM_LEVELS

from .cbuild import build_shared
from .drive import DriveMotor
from .friction import RigCurve
from .params import RigParams
from .physics import MIN_SPEED_MPS, RigState

C_DIR = Path(__file__).resolve().parent / "c"
PROTOCOL_C_DIR = Path(__file__).resolve().parent.parent / "firmware_protocol" / "c"  # abs_rig.h: the DBC's enums
# C11 as the project's C is; no contraction of a * b + c into one rounding (Python rounds each).
FLAGS = ("-std=c11", "-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-Wall", "-Wextra",
         "-Wpedantic", "-Werror")
ENGINE_ENV = "RIG_SIM_REPLAY"   # "python": never the C replay


class _Plant(ctypes.Structure):
    _fields_ = [(name, ctypes.c_double) for name in (
        "r1", "r2", "inv_fade", "inv_eps", "mg", "m10", "m20", "d1", "d2", "lever", "sin_phi", "cos_phi",
        "inv_j1", "inv_j2", "lag", "min_speed_mps", "c1", "c2", "c3", "c4", "a", "p", "stall_torque_nm",
        "no_load_speed_radps", "brake_gain_nm", "brake_offset_nm", "brake_dead_zone_duty", "duty_clamp")] + [
        ("quantise", ctypes.c_int32)] + [(name, ctypes.c_double) for name in (
            "pwm_levels", "spin_up_radps", "min_speed_radps", "overspeed_radps", "period_s", "step_slack",
            "watchdog_timeout_s", "stopped_speed_radps", "stopped_hold_s")]


class _State(ctypes.Structure):
    _fields_ = [(name, ctypes.c_double) for name in (
        "wheel_omega_radps", "road_omega_radps", "brake_torque_nm", "wheel_angle_rad", "road_angle_rad", "time_s",
        "last_command_s")] + [(name, ctypes.c_int32) for name in (
            "has_last_command", "state", "fault_watchdog", "fault_overspeed")] + [(name, ctypes.c_double) for name in (
                "commanded_brake_duty", "commanded_drive_duty", "brake_target_nm", "applied_drive_duty",
                "standstill_since_s")] + [("standstill_resting", ctypes.c_int32)]


_library: ctypes.CDLL | None = None
_why_not: str | None = None


def engine() -> str:
    """What fit.simulate runs on: 'C' or 'Python (why)'."""
    return "C" if _load() is not None else f"Python ({_why_not})"


def _load() -> ctypes.CDLL | None:
    global _library, _why_not
    if _library is not None or _why_not is not None:
        return _library
    if os.environ.get(ENGINE_ENV) == "python":
        _why_not = f"{ENGINE_ENV}=python"
        return None
    lib, why = build_shared("rig_replay", (C_DIR / "replay.c",), (C_DIR / "replay.h", PROTOCOL_C_DIR / "abs_rig.h"),
                            (PROTOCOL_C_DIR,), FLAGS)
    if lib is None:
        _why_not = f"{why}: about 50 times slower" if "compiler" in why else why
        return None
    library = ctypes.CDLL(str(lib))
    library.rig_replay_init.argtypes = [ctypes.POINTER(_State)]
    library.rig_replay.restype = ctypes.c_int64
    library.rig_replay.argtypes = [ctypes.POINTER(_Plant), ctypes.POINTER(_State), ctypes.c_int64,
                                   *[ctypes.c_void_p] * 4, ctypes.c_int64, *[ctypes.c_void_p] * 6]
    library.rig_replay_physics_steps.restype = None
    library.rig_replay_physics_steps.argtypes = [ctypes.POINTER(_Plant), ctypes.POINTER(_State), ctypes.c_int32,
                                                 ctypes.c_double, ctypes.c_double, ctypes.c_double]
    _library = library
    return library


class CommandArrays:
    """A run's commands as the C replay takes them, built once per run."""

    def __init__(self, t_s: np.ndarray, commands: tuple[BrakeCommand, ...]):
        self.t_s = np.ascontiguousarray(t_s, dtype=np.float64)
        self.request = np.array([int(c.request) for c in commands], dtype=np.int32)
        self.brake_duty = np.array([c.brake_duty for c in commands], dtype=np.float64)
        self.drive_duty = np.array([c.drive_duty for c in commands], dtype=np.float64)


def bind(firmware: object) -> _Plant | None:
    """The C plant of a fresh ReplayModel (its physics bound as rig_derivatives binds them), or
    None where the replay cannot mirror it (another road than the rig's own curve, a brake
    dead time)."""
    from .hardware import STEP_SLACK
    from .replay_model import STOPPED_HOLD_S, STOPPED_SPEED_RADPS, ReplayModel
    assert isinstance(firmware, ReplayModel)
    physics, actuator = firmware.physics, firmware.actuator
    surface = physics.road
    if not isinstance(surface, RigCurve) or actuator._config.dead_time_ms or physics.substeps != 1 \
            or physics.direct_brake:
        return None
    p = firmware.params
    return _Plant(
        **physics_fields(p, surface, firmware.plant.drive),
        brake_gain_nm=p.brake_gain_nm, brake_offset_nm=p.brake_offset_nm, brake_dead_zone_duty=p.brake_dead_zone_duty,
        duty_clamp=actuator._config.duty_clamp, quantise=int(actuator._config.quantise), pwm_levels=float(PWM_LEVELS),
        spin_up_radps=firmware.spin_up_radps, min_speed_radps=firmware.min_speed_radps,
        overspeed_radps=firmware.overspeed_radps, period_s=PERIOD_S, step_slack=STEP_SLACK,
        watchdog_timeout_s=WATCHDOG_TIMEOUT_S, stopped_speed_radps=STOPPED_SPEED_RADPS, stopped_hold_s=STOPPED_HOLD_S)


def physics_fields(p: RigParams, surface: RigCurve, drive: DriveMotor) -> dict[str, float]:
    """The plant's physics fields, bound as physics.rig_derivatives binds them (with lag)."""
    return dict(
        r1=p.wheel_radius_m, r2=p.road_radius_m, inv_fade=1.0 / p.friction_fade_speed_mps,
        inv_eps=1.0 / p.sign_smoothing_radps, mg=p.gravity_moment_nm, m10=p.wheel_static_nm, m20=p.road_static_nm,
        d1=p.wheel_viscous_nms, d2=p.road_viscous_nms, lever=p.lever_length_m, sin_phi=p.sin_phi, cos_phi=p.cos_phi,
        inv_j1=1.0 / p.wheel_inertia_kgm2, inv_j2=1.0 / p.road_inertia_kgm2, lag=p.brake_lag_per_s,
        min_speed_mps=MIN_SPEED_MPS, c1=surface.c1, c2=surface.c2, c3=surface.c3, c4=surface.c4, a=surface.a,
        p=surface.p, stall_torque_nm=drive.stall_torque_nm, no_load_speed_radps=drive.no_load_speed_radps)


class PhysicsSteps:
    """physics.RigPhysics.step's RK4 in C (rig_replay_physics_steps), on a RigState: the
    same arithmetic to the last bit (tests/test_replay_c.py), about a tenth of the CPU."""

    def __init__(self, library: ctypes.CDLL, params: RigParams, surface: RigCurve, drive: DriveMotor):
        self._plant = _Plant(**physics_fields(params, surface, drive))
        self._state = _State()
        self._steps = library.rig_replay_physics_steps
        self._plant_ref, self._state_ref = ctypes.byref(self._plant), ctypes.byref(self._state)

    def __call__(self, st: RigState, substeps: int, h: float, brake_target_nm: float, drive_duty: float) -> None:
        c = self._state
        c.wheel_omega_radps, c.road_omega_radps, c.brake_torque_nm = st.wheel_omega_radps, st.road_omega_radps, \
            st.brake_torque_nm
        c.wheel_angle_rad, c.road_angle_rad = st.wheel_angle_rad, st.road_angle_rad
        self._steps(self._plant_ref, self._state_ref, substeps, h, brake_target_nm, drive_duty)
        st.wheel_omega_radps, st.road_omega_radps, st.brake_torque_nm = c.wheel_omega_radps, c.road_omega_radps, \
            c.brake_torque_nm
        st.wheel_angle_rad, st.road_angle_rad = c.wheel_angle_rad, c.road_angle_rad


def physics_steps(params: RigParams, surface: object, drive: DriveMotor) -> tuple[PhysicsSteps | None, str]:
    """(the C step for this plant, '') or (None, why the physics stays in Python): another
    road than the rig's own curve, or no C replay (engine())."""
    if not isinstance(surface, RigCurve):
        return None, f"the road {type(surface).__name__} is not the rig's own curve"
    library = _load()
    if library is None:
        return None, str(_why_not)
    return PhysicsSteps(library, params, surface, drive), ""


def replay(plant: _Plant, commands: CommandArrays, reply_index: np.ndarray,
           resets: dict[int, tuple[float, float]]) -> tuple[np.ndarray, np.ndarray] | None:
    """Both shaft angles [rad] at each of these replies, or None without the C replay."""
    library = _load()
    if library is None:
        return None
    n = len(reply_index)
    index = np.ascontiguousarray(reply_index, dtype=np.int64)
    flag = np.zeros(n, dtype=np.uint8)
    wheel_reset, road_reset = np.zeros(n), np.zeros(n)
    for j, (w, r) in resets.items():
        if j < n:
            flag[j], wheel_reset[j], road_reset[j] = 1, w, r
    wheel, road = np.zeros(n), np.zeros(n)
    state = _State()
    library.rig_replay_init(ctypes.byref(state))
    done = library.rig_replay(ctypes.byref(plant), ctypes.byref(state), len(commands.t_s), commands.t_s.ctypes.data,
                              commands.request.ctypes.data, commands.brake_duty.ctypes.data,
                              commands.drive_duty.ctypes.data, n, index.ctypes.data, flag.ctypes.data,
                              wheel_reset.ctypes.data, road_reset.ctypes.data, wheel.ctypes.data, road.ctypes.data)
    return wheel[:done], road[:done]
