"""The classic bang-bang slip controller of the rig maker's demos, a baseline.

Full brake while the slip is below the reference, none above it, with a hysteresis
band around the reference so that it switches at most once per crossing of the band.
"""

from __future__ import annotations


class SlipRelay:
    def __init__(self, band: float, on_torque_nm: float):
        self.half_band = band / 2.0
        self.on_torque_nm = on_torque_nm
        self.on = True   # brake start: the slip is below any reference

    def update(self, error: float) -> float:
        """Brake torque [N m] for the slip error e = slip_ref - slip."""
        if error > self.half_band:
            self.on = True
        elif error < -self.half_band:
            self.on = False
        return self.on_torque_nm if self.on else 0.0
