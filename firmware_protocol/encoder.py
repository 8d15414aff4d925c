"""What an encoder count means on the rig, for both sides of the link."""

import math

COUNTS_PER_REV = 4096  # 1024 lines x 4 (quadrature)
RAD_PER_COUNT = 2.0 * math.pi / COUNTS_PER_REV
COUNTER_BITS = 32  # the rig's hardware counters; they wrap


def count_delta(count_now: int, count_prev: int, bits: int = COUNTER_BITS) -> int:
    """Signed difference of two wrapping counter readings (shortest way round)."""
    half = 1 << (bits - 1)
    return ((count_now - count_prev + half) % (1 << bits)) - half
