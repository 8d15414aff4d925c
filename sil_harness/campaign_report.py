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

import numpy as np

from firmware_protocol.files import AtomicFile


def table_rows(out: Path) -> list[dict]:
    retried_path = out / "retried.json"
    retried = set(json.loads(retried_path.read_text())["runs"]) if retried_path.exists() else set()
    rows = []
    for path in sorted((out / "runs").glob("*.json")):
        record = json.loads(path.read_text())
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


def write_report(out: Path) -> int:
    """report.png from results.csv: slip RMS and stop-distance ratio by controller and run label."""
    path = out / "results.csv"
    if not path.exists():
        raise ValueError(f"{path} not found: give the folder of a campaign")
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    groups: dict[tuple[str, str], list[dict]] = {}
    for row in rows:
        groups.setdefault((row["controller"], row["label"]), []).append(row)
    names = [f"{c}\n{label}" for c, label in groups]
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 1.4 * len(groups) + 2), 4))
    for ax, column, title in ((axes[0], "slip_rms_mean", "slip RMS error (mean over segments)"),
                              (axes[1], "stop_distance_ratio", "stop distance / ideal stop")):
        values = [[float(r[column]) for r in g if r.get(column) not in (None, "")] for g in groups.values()]
        ax.bar(range(len(values)), [np.median(v) if v else np.nan for v in values],
               yerr=[np.ptp(v) / 2 if v else 0.0 for v in values], capsize=3)
        flat = [x for v in values for x in v]
        if column == "stop_distance_ratio" and flat:  # near 1: bars from 0 would hide the differences
            ax.set_ylim(min(1.0, min(flat)) - 0.005, max(flat) + 0.005)
        ax.set_xticks(range(len(values)), names, fontsize=7)
        ax.set_title(title, fontsize=9)
    fig.suptitle(f"{out.name}: {len(rows)} runs (median, bar: half the range)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "report.png", dpi=110)
    plt.close(fig)
    return len(rows)
