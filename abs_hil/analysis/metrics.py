"""Quality of a braking run: per-road-segment slip tracking, the PD's share of control and
the brake's chatter."""

from __future__ import annotations

import numpy as np

CHATTER_WINDOW_S = 0.05


def moving_average(x: np.ndarray, window_s: float, t_s: np.ndarray) -> np.ndarray:
    """Centred moving average over window_s (samples at the median step of t_s); the
    window shrinks at the ends instead of padding."""
    if len(x) < 2:
        return x.astype(float)
    # at most the whole series: a longer kernel would make numpy's "same" output longer than x
    n = min(max(1, int(round(window_s / float(np.median(np.diff(t_s)))))), len(x))
    kernel = np.ones(n)
    return np.convolve(x, kernel, mode="same") / np.convolve(np.ones(len(x)), kernel, mode="same")


def segment_metrics(t_s: np.ndarray, road: np.ndarray, slip_true: np.ndarray,
                    slip_ref: np.ndarray, tau_c: np.ndarray, tau: np.ndarray,
                    tau_brake: np.ndarray, t_end_s: float) -> list[dict]:
    """One entry per contiguous road segment before t_end_s; figures over its second half.

    pd_share = sum|tau_c| / sum|tau|: 0 once the NFFC has taken over (Fig. 6).
    chatter_nm = RMS of the torque commanded to the brake (tau_brake) about its own centred
    50 ms moving average: what a brake that follows its command would shake with (a steady
    or slowly moving command gives 0).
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
        wobble = tau_brake[sel] - moving_average(tau_brake[sel], CHATTER_WINDOW_S, t_s[sel])
        segments.append({
            "road": str(road[start]),
            "t_start_s": round(t0, 6),
            "t_end_s": round(t1, 6),
            "slip_ref": float(np.mean(slip_ref[half])),
            "slip_rms_error": float(np.sqrt(np.mean(err * err))),
            "pd_share": float(np.sum(np.abs(tau_c[half])) / total) if total > 0 else None,
            "chatter_nm": float(np.sqrt(np.mean(wobble[half - start] ** 2))),
        })
        start = i
    return segments
