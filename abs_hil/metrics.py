"""Quality of a braking run: per-road-segment slip tracking and the PD's share of control."""

from __future__ import annotations

import numpy as np


def segment_metrics(t_s: np.ndarray, road: np.ndarray, slip_true: np.ndarray,
                    slip_ref: np.ndarray, tau_c: np.ndarray, tau: np.ndarray,
                    t_end_s: float) -> list[dict]:
    """One entry per contiguous road segment before t_end_s; figures over its second half.

    pd_share = sum|tau_c| / sum|tau|: 0 once the NFFC has taken over (Fig. 6).
    """
    keep = t_s < t_end_s
    t_s, road = t_s[keep], road[keep]
    segments = []
    start = 0
    for i in range(1, len(t_s) + 1):
        if i < len(t_s) and road[i] == road[start]:
            continue
        t0, t1 = float(t_s[start]), float(t_s[i - 1])
        sel = np.arange(start, i)
        half = sel[t_s[sel] >= 0.5 * (t0 + t1)]
        err = slip_true[half] - slip_ref[half]
        total = float(np.sum(np.abs(tau[half])))
        segments.append({
            "road": str(road[start]),
            "t_start_s": round(t0, 6),
            "t_end_s": round(t1, 6),
            "slip_ref": float(np.mean(slip_ref[half])),
            "slip_rms_error": float(np.sqrt(np.mean(err * err))),
            "pd_share": float(np.sum(np.abs(tau_c[half])) / total) if total > 0 else None,
        })
        start = i
    return segments
