"""The rig's incremental encoders: integer counts of a wrapping hardware counter."""

from __future__ import annotations

import math

from firmware_protocol.encoder import COUNTER_BITS, RAD_PER_COUNT


def encoder_count(angle_rad: float, bits: int = COUNTER_BITS) -> int:
    """Counter reading for a shaft angle measured from the reset position."""
    return math.floor(angle_rad / RAD_PER_COUNT) % (1 << bits)
