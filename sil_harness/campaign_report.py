"""A campaign's results table (results.csv, results.parquet) and its summary plot.

One row per run, from DIR/runs/*.json: the run's id and label, its overrides, the
controller, per reference segment the slip RMS error, PD share and chatter, and their
means, the stop distance and its ratio to the ideal stop, and whether the run had to be
retried. `abs-hil campaign --report DIR` redraws
the plot from the table alone.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from firmware_protocol.files import AtomicFile

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def run_records(out: Path) -> list[dict]:
    """The campaign folder's run records (DIR/runs/<id>.json), in id order."""
    return [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]


def table_rows(out: Path) -> list[dict]:
    retried_path = out / "retried.json"
    retried = set(json.loads(retried_path.read_text())["runs"]) if retried_path.exists() else set()
    rows = []
    for record in run_records(out):
        s = record["summary"]
        segments = s.get("segments", [])
        rms = [seg["slip_rms_error"] for seg in segments if seg.get("slip_rms_error") is not None]
        shares = [seg["pd_share"] for seg in segments if seg.get("pd_share") is not None]
        chatter = [seg["chatter_nm"] for seg in segments if seg.get("chatter_nm") is not None]
        row = {"id": record["id"], "label": record["label"] or "base", "kind": record["kind"],
               "controller": s.get("controller"), "result": s.get("result", "done"),
               "slip_rms_mean": float(np.mean(rms)) if rms else None,
               "pd_share_mean": float(np.mean(shares)) if shares else None,
               "chatter_mean_nm": float(np.mean(chatter)) if chatter else None,
               "stop_distance_m": s.get("stop_distance_m"), "stop_distance_ratio": s.get("stop_distance_ratio"),
               "run_wall_s": record.get("worker", {}).get("wall_s"), "run_cpu_s": record.get("worker", {}).get("cpu_s"),
               "retried": record["id"] in retried}
        for seg in segments:
            road = seg["road"]
            row.update({f"slip_rms_{road}": seg["slip_rms_error"], f"pd_share_{road}": seg.get("pd_share"),
                        f"chatter_{road}": seg.get("chatter_nm")})
        row.update({key: value for key, value in record["overrides"].items()})
        rows.append(row)
    return rows


def write_table(out: Path) -> int:
    rows = table_rows(out)
    columns = list(dict.fromkeys(k for row in rows for k in row))
    with AtomicFile(out / "results.csv", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    import pyarrow as pa
    import pyarrow.parquet as pq
    table = pa.table({c: [None if r.get(c) is None else str(r[c]) if isinstance(r.get(c), (list, dict)) else r[c]
                          for r in rows] for c in columns})
    pq.write_table(table, out / "results.parquet")
    return len(rows)


# The panels of report.png: column, title, and whether its axis is logarithmic (slip RMS
# and chatter span decades between controllers: on a linear axis NFFC+PD's bars vanish).
PANELS = (("slip_rms_mean", "slip RMS error (mean over phases)", True),
          ("stop_distance_ratio", "stop distance / ideal stop", False),
          ("pd_share_mean", "PD share", False),
          ("chatter_mean_nm", "chatter [N m]", True))
ROW_IN = 0.28  # figure height per bar: at 100 dpi 28 px, over twice an 8-point label's height


def _number(text: str | None) -> float | None:
    try:
        return None if text in (None, "") else float(text)
    except ValueError:
        return None


def swept_axes(rows: list[dict], reserved: set[str]) -> list[str]:
    """The override columns whose values differ between runs, in the table's order."""
    keys = [k for k in rows[0] if k not in reserved] if rows else []
    return [k for k in keys if len({r.get(k) for r in rows}) > 1 and "." in k and not k.endswith(".mode")]


def report_figure(rows: list[dict], title: str) -> Figure:
    """Horizontal bars grouped by what was swept (one group per combination of the swept
    axes and run labels), a colour per controller with a legend, four panels."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter
    reserved = {"id", "label", "kind", "controller", "result", "retried"}
    axes_keys = swept_axes(rows, reserved)
    labels = list(dict.fromkeys(r["label"] for r in rows))
    # A label that only names the controller (a run list of NFFC+PD and PD alone) says
    # nothing the colour does not; a scenario's label (compare's) is the group itself.
    pairs = {(r["label"], r["controller"]) for r in rows}
    by_label = len(labels) > 1 and not len(pairs) == len(labels) == len({r["controller"] for r in rows})
    if by_label:  # then only what varies within a label's runs
        axes_keys = [k for k in axes_keys if any(len({r.get(k) for r in rows if r["label"] == lab}) > 1
                                                 for lab in labels)]

    def group_of(row: dict) -> str:
        parts = [f"{k.rsplit('.', 1)[-1]}={row[k]}" for k in axes_keys if row.get(k) not in (None, "")]
        if by_label or not parts:
            parts.insert(0, row["label"])
        return ", ".join(parts)

    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    groups = list(dict.fromkeys(group_of(r) for r in rows))
    cells: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        cells.setdefault((group_of(r), r["controller"]), []).append(r)
    n_bars = len(groups) * len(controllers)
    height = max(3.0, ROW_IN * n_bars + 1.6)
    fig, axes = plt.subplots(1, len(PANELS), figsize=(16, height), sharey=True)
    bar_h = 0.8 / len(controllers)
    y = np.arange(len(groups))
    for ax, (column, panel_title, log) in zip(axes, PANELS, strict=True):
        for i, controller in enumerate(controllers):
            values = [[v for v in (_number(r.get(column)) for r in cells.get((g, controller), [])) if v is not None]
                      for g in groups]
            med = [float(np.median(v)) if v else np.nan for v in values]
            half = [float(np.ptp(v)) / 2 if len(v) > 1 else 0.0 for v in values]
            ax.barh(y + (i - (len(controllers) - 1) / 2) * bar_h, med, bar_h, xerr=half, capsize=2,
                    color=f"C{i}", label=controller)
        flat = [v for r in rows if (v := _number(r.get(column))) is not None]
        if log and flat and min(flat) > 0:
            ax.set_xscale("log")
            ax.set_xlim(min(flat) / 2, max(flat) * 2)  # bars from the left edge: all of them visible
            ax.xaxis.set_minor_formatter(NullFormatter())  # within a decade its labels run into each other
        if column == "stop_distance_ratio" and flat:  # near 1: bars from 0 would hide the differences
            ax.set_xlim(min(1.0, min(flat)) - 0.005, max(flat) + 0.005)
        ax.set_title(panel_title, fontsize=9)
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(y, groups, fontsize=8)
    axes[0].invert_yaxis()
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, title="controller", fontsize=8, loc="upper right", ncol=len(controllers))
    swept = ", ".join(dict.fromkeys(["run label"] * by_label + [k.rsplit(".", 1)[-1] for k in axes_keys])) \
        or "the listed runs"
    fig.suptitle(f"{title}: {len(rows)} runs by {swept} (median; whiskers: half the range of repeats)",
                 fontsize=9, x=0.01, ha="left")
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.55 / height))  # room for the legend above the panels
    return fig


def write_report(out: Path) -> int:
    """report.png from results.csv (report_figure)."""
    path = out / "results.csv"
    if not path.exists():
        raise ValueError(f"{path} not found: give the folder of a campaign")
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise ValueError(f"{path}: no runs")
    import matplotlib.pyplot as plt
    fig = report_figure(rows, out.name)
    fig.savefig(out / "report.png", dpi=100)
    plt.close(fig)
    return len(rows)
