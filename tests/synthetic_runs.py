"""A synthetic identification run: replies every ms of given wheel angles, as an encoder
counts them, for the fit's and the torque points' unit tests."""

from pathlib import Path

import numpy as np

from firmware_protocol.encoder import RAD_PER_COUNT
from firmware_protocol.frames import BrakeCommand, Request
from rig_sim.bus_record import BusRecord


def record(wheel_rad: np.ndarray, road_rad: np.ndarray, jitter: int = 0, seed: int = 3) -> BusRecord:
    """Replies every ms of these angles, as an encoder counts them (floor, plus a jitter)."""
    n = len(wheel_rad)
    rng = np.random.default_rng(seed)
    noise = [rng.integers(-jitter, jitter + 1, n) * (np.arange(n) > 0) for _ in range(2)]  # none on the first
    counts = [np.floor(a / RAD_PER_COUNT) + e for a, e in zip((wheel_rad, road_rad), noise, strict=True)]
    return BusRecord(Path("synthetic"), "coast_down", 20.0, 10.0, 80.0, np.arange(n) * 1e-3,
                     (BrakeCommand(Request.RELEASE, 0, 0.0, 0.0),) * n, np.arange(n), counts[0] - counts[0][0],
                     counts[1] - counts[1][0])
