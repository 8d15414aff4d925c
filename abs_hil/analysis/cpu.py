"""CPU of one process per phase of the experiment: user+system seconds per wall second.

Each process records its own cumulative CPU time (`time.process_time()`) against its
own time base and phase: the loop per cycle in trace.csv, the emulator per firmware tick
in truth.csv, the logger per drain. One function turns any of those into shares, so the
three processes are measured alike.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

FINAL_WINDOW_S = 1.0   # the share over the last second before STOPPED is reported too
MIN_PHASE_S = 0.25     # a phase shorter than this in all (RESTART: 2 ms) is too short to tell a share


def cpu_shares(t_s: ArrayLike, phase: ArrayLike, cpu_s: ArrayLike, stopped: str = "STOPPED") -> dict:
    """{phase: share, ..., 'last_1s_before_STOPPED': share, 'run': share}.

    Sample i closes the interval (t[i-1], t[i]], which belongs to phase[i]; phases that lasted
    under MIN_PHASE_S in all are left out. The final-second figure is the worst over every
    entry into `stopped` (a bench repeats the experiment).
    """
    t = np.asarray(t_s, dtype=float)
    cpu = np.asarray(cpu_s, dtype=float)
    names = np.asarray(phase)
    if len(t) < 2 or t[-1] <= t[0]:
        return {}
    dt, dcpu, closing = np.diff(t), np.diff(cpu), names[1:]
    shares = {}
    for name in dict.fromkeys(closing.tolist()):
        sel = closing == name
        wall = float(dt[sel].sum())
        if wall >= MIN_PHASE_S:
            shares[str(name)] = round(float(dcpu[sel].sum()) / wall, 4)
    entries = np.flatnonzero((names[1:] == stopped) & (names[:-1] != stopped)) + 1
    finals = [(cpu[i] - np.interp(t[i] - FINAL_WINDOW_S, t, cpu)) / FINAL_WINDOW_S
              for i in entries if t[i] - FINAL_WINDOW_S >= t[0]]
    if finals:
        shares[f"last_{FINAL_WINDOW_S:g}s_before_{stopped}"] = round(float(max(finals)), 4)
    shares["run"] = round(float((cpu[-1] - cpu[0]) / (t[-1] - t[0])), 4)
    return shares
