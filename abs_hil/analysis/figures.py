"""PNG figures of a run, laid out like the paper's Figs. 5, 6, 7 and 9-10."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from abs_hil.safety.supervisor import Phase

if TYPE_CHECKING:  # matplotlib loads only when a figure is drawn
    from matplotlib.figure import Figure


def write_figures(columns: dict[str, np.ndarray], out_dir: Path, summary: dict) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = columns["t_s"]
    # The scenario's ABS part, as the paper shows it; the stop that follows is not plotted.
    win = t <= summary["scenario_duration_s"]
    abs_part = win & (columns["phase"] == Phase.ABS.name)
    title = f"{summary['controller']}, {summary['fidelity']} fidelity"
    paths = []

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(t[win], columns["slip_ref"][win], "k--", label="reference")
    ax.plot(t[win], columns["slip_true"][win], label="slip (true)")
    if summary["fidelity"] == "rig":
        ax.plot(t[win], columns["slip_est"][win], alpha=0.6, label="slip (estimated)")
    ax.set(xlabel="Time (s)", ylabel="Wheel slip", title=f"Wheel slip (Fig. 5) - {title}")
    ax.legend()
    paths.append(_save(fig, out_dir / "fig5_slip.png"))

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(t[win], columns["tau_c"][win], label="tau_c (PD)")
    ax.plot(t[win], columns["tau_n"][win], label="tau_n (NFFC)")
    ax.plot(t[win], columns["tau"][win], alpha=0.5, label="tau = tau_c - tau_n")
    ax.set(xlabel="Time (s)", ylabel="Torque (N m)", title=f"Control signals (Fig. 6) - {title}")
    ax.legend()
    paths.append(_save(fig, out_dir / "fig6_control.png"))

    fig, ax = plt.subplots(figsize=(6, 5))
    e, edot = columns["e"][abs_part], columns["e_dot"][abs_part]
    ax.plot(e, edot, lw=0.8, label="(e, de/dt)")
    w = summary.get("sliding_slope_per_s")
    if w:
        e_line = np.linspace(min(e.min(), -0.01), max(e.max(), 0.01), 2)
        ax.plot(e_line, -w * e_line, "k--", label=f"Sp = 0 (w = kP/kD = {w:g}/s)")
    ax.set(xlabel="Error", ylabel="Time derivative of error", title=f"Error phase plane (Fig. 7) - {title}")
    ax.legend()
    paths.append(_save(fig, out_dir / "fig7_phase.png"))

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    first, last = np.argmax(abs_part), len(t) - 1 - np.argmax(abs_part[::-1])
    for ax, offset, span, label in ((axes[0], 0, (-0.02, 0.04), "Error"),
                                    (axes[1], 3, (-5, 10), "Time derivative of error")):
        x = np.linspace(span[0], span[1], 500)
        for idx, style, when in ((first, "--", "initial"), (last, "-", "final")):
            for i in range(3):
                c = columns[f"mf_c{offset + i + 1}"][idx]
                s = columns[f"mf_sigma{offset + i + 1}"][idx]
                ax.plot(x, np.exp(-((x - c) / s) ** 2), style, color=f"C{i}",
                        label=f"MF{i + 1} {when}")
        ax.set(xlabel=label, ylabel="Membership", ylim=(0, 1.05))
        ax.legend(fontsize=7)
    axes[0].set_title("MFs for error (Fig. 9)")
    axes[1].set_title("MFs for error rate (Fig. 10)")
    paths.append(_save(fig, out_dir / "fig9_10_mfs.png"))
    return paths


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path
