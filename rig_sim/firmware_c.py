"""firmware/core/abs_rig_fw.c, the firmware a rig runs, loaded into the emulator with ctypes.

`CFirmwareCore` has FirmwareCore's interface (rig_sim/firmware_core.py), call for call; the
library is built on first use with the machine's C compiler (rig_sim/cbuild.py). Nothing
here decides anything: every rule is the C core's.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path

from firmware_protocol.contract import FirmwareLimits
from firmware_protocol.frames import FirmwareState

from .cbuild import build_shared
from .firmware_core import STATE_FIELDS, Output

ROOT = Path(__file__).resolve().parent.parent
CORE_DIR = ROOT / "firmware" / "core"
CODEC_DIR = ROOT / "firmware" / "codec"
E2E_DIR = ROOT / "firmware_protocol" / "c"
SOURCES = (CORE_DIR / "abs_rig_fw.c", CODEC_DIR / "abs_rig.c", E2E_DIR / "abs_rig_e2e.c")
HEADERS = (CORE_DIR / "abs_rig_fw.h", CODEC_DIR / "abs_rig.h", E2E_DIR / "abs_rig_e2e.h", E2E_DIR / "abs_rig_e2e_ids.h")
INCLUDE_DIRS = (CORE_DIR, CODEC_DIR, E2E_DIR)
FLAGS = ("-std=c11", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Wpedantic", "-Werror")
# A build of the core to load in place of the one built from firmware/core/ (make mutation's
# mutants: tests/c_mutation_score.py); never set in a run.
LIBRARY_ENV = "ABS_RIG_FW_LIBRARY"


class Limits(ctypes.Structure):
    _fields_ = [("spin_up_counts", ctypes.c_int32), ("min_speed_counts", ctypes.c_int32),
                ("overspeed_counts", ctypes.c_int32)] + [(name, ctypes.c_uint16) for name in (
                    "brake_clamp_pwm", "spin_up_raw", "min_speed_raw", "overspeed_raw", "brake_clamp_raw")]


class Frame(ctypes.Structure):
    _fields_ = [("id", ctypes.c_uint32), ("data", ctypes.c_uint8 * 8)]


class COutput(ctypes.Structure):
    _fields_ = [("n_frames", ctypes.c_uint32), ("frames", Frame * 3), ("brake_pwm", ctypes.c_uint16),
                ("drive_pwm", ctypes.c_uint16), ("state", ctypes.c_uint8)]


_library: ctypes.CDLL | None = None


class FirmwareUnavailable(RuntimeError):
    """The C core cannot be built here (no compiler, or it does not compile)."""


def load(flags: tuple[str, ...] = FLAGS, name: str = "abs_rig_fw") -> ctypes.CDLL:
    global _library
    if _library is not None and flags == FLAGS:
        return _library
    given = os.environ.get(LIBRARY_ENV)
    lib_path, why = (Path(given), "") if given else build_shared(name, SOURCES, HEADERS, INCLUDE_DIRS, flags)
    if lib_path is None:
        raise FirmwareUnavailable(f"the C firmware core: {why}")
    lib = ctypes.CDLL(str(lib_path))
    lib.abs_rig_fw_init.argtypes = [ctypes.c_void_p, ctypes.POINTER(Limits)]
    lib.abs_rig_fw_init.restype = ctypes.c_int
    lib.abs_rig_fw_on_frame.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_char_p, ctypes.c_size_t,
                                        ctypes.c_uint32, ctypes.c_uint32, ctypes.c_uint32, ctypes.POINTER(COutput)]
    lib.abs_rig_fw_on_frame.restype = None
    lib.abs_rig_fw_tick.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_uint32, ctypes.c_uint32,
                                    ctypes.POINTER(COutput)]
    lib.abs_rig_fw_tick.restype = None
    lib.abs_rig_fw_note_reply_delay.argtypes = [ctypes.c_void_p, ctypes.c_uint32]
    lib.abs_rig_fw_note_reply_delay.restype = None
    lib.abs_rig_fw_snapshot.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint32), ctypes.c_size_t]
    lib.abs_rig_fw_snapshot.restype = ctypes.c_size_t
    lib.abs_rig_fw_size.restype = ctypes.c_size_t
    if flags == FLAGS:
        _library = lib
    return lib


U32 = 0xFFFFFFFF


class CFirmwareCore:
    """The C core behind FirmwareCore's interface."""

    def __init__(self, limits: FirmwareLimits, library: ctypes.CDLL | None = None):
        limits.check()
        self.limits = limits
        lib = self._lib = library or load()
        self._fw = ctypes.create_string_buffer(lib.abs_rig_fw_size())
        self._c_limits = Limits(limits.spin_up_counts, limits.min_speed_counts, limits.overspeed_counts,
                                limits.brake_clamp_pwm, limits.spin_up_raw, limits.min_speed_raw,
                                limits.overspeed_raw, limits.brake_clamp_raw)
        if lib.abs_rig_fw_init(self._fw, ctypes.byref(self._c_limits)) != 0:
            raise ValueError(f"the C firmware core refused its limits: {limits}")
        self._out = COutput()
        self._values = (ctypes.c_uint32 * len(STATE_FIELDS))()
        self._on_frame, self._tick = lib.abs_rig_fw_on_frame, lib.abs_rig_fw_tick
        self.state = FirmwareState.IDLE

    def on_frame(self, frame_id: int, data: bytes | None, t_us: int, wheel_count: int, road_count: int) -> Output:
        self._on_frame(self._fw, frame_id & U32, data, 0 if data is None else len(data), t_us & U32,
                       wheel_count & U32, road_count & U32, self._out)
        return self._output()

    def tick(self, t_us: int, wheel_count: int, road_count: int) -> Output:
        self._tick(self._fw, t_us & U32, wheel_count & U32, road_count & U32, self._out)
        return self._output()

    def note_reply_delay(self, delay_us: int) -> None:
        self._lib.abs_rig_fw_note_reply_delay(self._fw, delay_us & U32)

    def _output(self) -> Output:
        out = self._out
        self.state = state = FirmwareState(out.state)
        frames = tuple((f.id, bytes(f.data)) for f in out.frames[:out.n_frames]) if out.n_frames else ()
        return Output(frames, out.brake_pwm, out.drive_pwm, state)

    def snapshot(self) -> tuple[int, ...]:
        n = self._lib.abs_rig_fw_snapshot(self._fw, self._values, len(STATE_FIELDS))
        if n != len(STATE_FIELDS):
            raise RuntimeError(f"the C core's snapshot has {n} values, STATE_FIELDS {len(STATE_FIELDS)}")
        return tuple(self._values)

    def _field(self, name: str) -> int:
        return self.snapshot()[STATE_FIELDS.index(name)]

    @property
    def active(self) -> bool:
        return self.state in (FirmwareState.SPIN_UP, FirmwareState.BRAKING, FirmwareState.FULL_BRAKE)

    @property
    def bad_frames(self) -> int:
        return self._field("bad_frames")

    @property
    def fault_overspeed(self) -> bool:
        return bool(self._field("fault_overspeed"))

    @property
    def fault_watchdog(self) -> bool:
        return bool(self._field("fault_watchdog"))

    def rx_summary(self) -> dict[str, int]:
        v = dict(zip(STATE_FIELDS, self.snapshot(), strict=True))
        return {"OK": v["rx_ok"], "REPEATED": v["rx_repeated"], "OK_SOME_LOST": v["rx_ok_some_lost"],
                "WRONG_SEQUENCE": v["rx_wrong_sequence"], "WRONG_CRC": v["rx_wrong_crc"], "NO_NEW_DATA": 0,
                "WRONG_LENGTH": v["rx_wrong_length"], "UNDEFINED_VALUE": v["rx_undefined_value"],
                "STALE": v["rx_stale"]}
