"""`abs-hil report DIR`: one self-contained HTML page a person reads, for a HIL run's
folder, a campaign's or a bench's. Offline: the figures are PNGs inside the page (data:
URLs), no script, no font or style from elsewhere.

A run's page: the paper-style figures (slip against its reference, wheel and road speed,
the brake torque split into PD and NFFC, the learning weights, each with the phases
shaded), the loop's timing against the 0.8 ms reply deadline, the verdict, the summary's
figures, the config, and the machine, date and commit that the folder records.
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import io
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from abs_hil.analysis.summary import truth_at_cycles
from abs_hil.records.run_folder import RunFolder, UnreadableRunFolder, read_json, read_run_folder
from firmware_protocol.contract import KMH, PERIOD_S, REPLY_DEADLINE_S
from firmware_protocol.run_files import SUMMARY

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

REPORT_HTML = "report.html"
# The phases' shades, one colour each, the same in every figure and the legend.
PHASE_COLOURS = {"RESTART": "#dddddd", "SPIN_UP": "#cfe2f3", "ABS": "#fce5cd", "FULL_BRAKE": "#f4cccc",
                 "STOPPED": "#d9ead3", "FAULT": "#ea9999"}
_STYLE = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:2px 8px;text-align:left}
th{background:#eee}.pass{color:#1a7f37}.fail{color:#cf222e;font-weight:bold}img{max-width:100%}
pre{background:#f6f8fa;padding:0.5em;overflow:auto;max-height:30em}"""


def _matplotlib() -> Any:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _img(fig: Figure, alt: str) -> str:
    plt = _matplotlib()
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    data = base64.b64encode(buf.getvalue()).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _phase_spans(t: np.ndarray, phase: np.ndarray) -> list[tuple[float, float, str]]:
    change = np.flatnonzero(phase[1:] != phase[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(t)]])
    return [(float(t[a]), float(t[b - 1]), str(phase[a])) for a, b in zip(starts, ends, strict=True)]


def _shade(ax: Axes, spans: list[tuple[float, float, str]], legend: bool = False) -> None:
    seen = set()
    for t0, t1, name in spans:
        label = name if legend and name not in seen else None
        seen.add(name)
        ax.axvspan(t0, t1 + PERIOD_S, color=PHASE_COLOURS.get(name, "#eeeeee"), alpha=0.6, lw=0, label=label)


def _run_figures(run: RunFolder) -> list[str]:
    plt = _matplotlib()
    tr = run.trace
    t, phase = tr["t_s"], tr["phase"]
    spans = _phase_spans(t, phase)
    images = []

    fig, ax = plt.subplots(figsize=(10, 3.6))
    _shade(ax, spans, legend=True)
    truth_slip = truth_at_cycles(run.truth, tr["k"]) if run.truth is not None else None
    if truth_slip is not None:
        ax.plot(t, truth_slip, color="C0", lw=1.0, label="slip (emulator truth)")
    ax.plot(t, tr["slip_est"], color="C1", lw=0.8, alpha=0.8, label="slip (controller estimate)")
    ax.plot(t, tr["slip_ref"], "k--", lw=1.0, label="reference")
    braking = phase == "ABS"  # the figures of the brake: its ABS part, and a little of either side
    window = (float(t[braking][0]) - 0.2, float(t[braking][-1]) + 0.3) if braking.any() else None
    if window:
        ax.set_xlim(*window)
    ax.set(xlabel="time since t0 (s)", ylabel="slip", title="Slip against its reference (cf. the paper's Fig. 5)",
           ylim=(-0.02, max(0.4, 2 * float(np.nanmax(tr["slip_ref"])))))
    ax.legend(loc="upper left", fontsize=8, ncol=2)
    images.append(_img(fig, "slip"))

    fig, ax = plt.subplots(figsize=(10, 3.6))
    _shade(ax, spans)
    ax.plot(t, tr["road_speed_mps"] / KMH, color="C2", label="road (estimate)")
    ax.plot(t, tr["wheel_speed_mps"] / KMH, color="C3", label="wheel (estimate)")
    ax.set(xlabel="time since t0 (s)", ylabel="speed (km/h)", title="Road and wheel speed")
    ax.legend(loc="upper left", fontsize=8)
    images.append(_img(fig, "speeds"))

    fig, ax = plt.subplots(figsize=(10, 3.6))
    _shade(ax, spans)
    ax.plot(t, tr["tau_c"], color="C0", lw=0.8, label="tau_c (PD)")
    ax.plot(t, tr["tau_n"], color="C1", lw=0.8, label="tau_n (NFFC)")
    ax.plot(t, tr["tau"], color="k", lw=0.8, alpha=0.6, label="tau (total)")
    if window:
        ax.set_xlim(*window)
    ax.set(xlabel="time since t0 (s)", ylabel="torque (N m)", title="Brake torque: PD and NFFC (cf. Fig. 6)")
    ax.legend(loc="upper left", fontsize=8)
    images.append(_img(fig, "torque"))

    fig, ax = plt.subplots(figsize=(10, 3.6))
    _shade(ax, spans)
    for i in range(1, 4):
        for j in range(1, 4):
            ax.plot(t, tr[f"f{i}{j}"], lw=0.8, label=f"f{i}{j}")
    if window:
        ax.set_xlim(*window)
    ax.set(xlabel="time since t0 (s)", ylabel="weight (N m)", title="NFFC consequent weights, learnt (eq. 19)")
    ax.legend(loc="upper left", fontsize=7, ncol=9)
    images.append(_img(fig, "weights"))

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    deadline_us = REPLY_DEADLINE_S * 1e6
    for ax, column, title, line in ((axes[0], "rtt_us", "round trip", deadline_us),
                                    (axes[1], "compute_us", "compute", None),
                                    (axes[2], "lateness_us", "wake lateness"
                                     + (" (lockstep: none)" if run.config.emulator.clock == "lockstep" else ""),
                                     None)):
        values = tr[column][tr[column] >= 0] if column == "rtt_us" else tr[column]
        values = values[np.isfinite(values)]
        if len(values):
            ax.hist(values, bins=60, color="C0", log=True)
        if line is not None:
            ax.axvline(line, color="C3", ls="--", label=f"reply deadline {line:.0f} us")
            ax.legend(fontsize=8)
        ax.set(xlabel=f"{column} (us)", ylabel="cycles", title=title)
    images.append(_img(fig, "timing"))
    return images


def _table(rows: list[list[Any]], head: list[str]) -> str:
    cells = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{cells}</tr>{body}</table>"


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return html.escape(f"{value:.4g}")
    return html.escape("-" if value is None else str(value))


def _verdict(summary: dict) -> str:
    verdict = summary.get("verdict")
    if verdict is None:
        return "<p>The config has no <code>expect:</code> block: no verdict.</p>"
    rows = [[f'<span class="{"pass" if c["pass"] else "fail"}">{"pass" if c["pass"] else "FAIL"}</span>',
             _fmt(c["name"]), _fmt(c["figure"]), _fmt(c["bound"]), _fmt(c.get("why", ""))] for c in verdict["checks"]]
    word = '<span class="pass">pass</span>' if verdict["pass"] else '<span class="fail">FAIL</span>'
    return f"<p>Verdict: {word}</p>" + _table(rows, ["", "expectation", "figure", "bound", "why"])


def _provenance(run: RunFolder) -> str:
    ran_on = (run.record or {}).get("ran_on", {})
    when = dt.datetime.fromtimestamp(run.t0_unix_s, dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    return (f"<p>Run {html.escape(run.path.name)}, started {when}; commit {_fmt(ran_on.get('commit'))}, "
            f"Python {_fmt(ran_on.get('python'))}, {_fmt(ran_on.get('system'))} {_fmt(ran_on.get('machine'))} "
            f"on {_fmt(ran_on.get('host'))}.</p>")


def run_report(run: RunFolder) -> str:
    s = run.summary
    figures = [("result", _fmt(s.get("result"))), ("controller", _fmt(s.get("controller"))),
               ("clock", _fmt(s.get("clock"))), ("cycles", _fmt(s.get("cycles"))),
               ("missed cycles", _fmt(s.get("missed_cycles"))), ("late cycles", _fmt(s.get("late_cycles"))),
               ("stop distance (m)", _fmt(s.get("stop_distance_m"))),
               ("stop / ideal", _fmt(s.get("stop_distance_ratio"))),
               ("slip measured against", _fmt(s.get("slip_measured_against")))]
    segments = [[_fmt(seg["road"]), _fmt(seg["slip_ref"]), _fmt(seg["slip_rms_error"]), _fmt(seg["pd_share"]),
                 _fmt(seg["chatter_nm"])] for seg in s.get("segments", [])]
    parts = [f"<h1>abs-hil run {html.escape(run.path.name)}</h1>", _provenance(run),
             "<h2>Verdict</h2>", _verdict(s),
             "<h2>Summary</h2>", _table([[k, v] for k, v in figures], ["figure", "value"]),
             _table(segments, ["reference phase", "slip_ref", "slip RMS", "PD share", "chatter (N m)"]),
             "<h2>Figures</h2>", *_run_figures(run),
             "<h2>Config</h2>", f"<pre>{html.escape(run.config_text)}</pre>"]
    return _page(f"abs-hil run {run.path.name}", parts)


def _page(title: str, parts: list[str]) -> str:
    return (f"<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{_STYLE}</style></head><body>\n" + "\n".join(parts) + "\n</body></html>\n")


def series_report(folder: Path) -> str:
    """A campaign's or a bench's folder: a row per run (its summary and verdict), and the
    campaign's own report.png where there is one."""
    rows = []
    for path in sorted(folder.glob("runs/*.json")):  # a campaign's records
        record = read_json(path)
        rows.append((f"{record.get('label') or record['id']} {record.get('overrides') or ''}", record["summary"]))
    for path in sorted(folder.glob("*/summary.json")):  # a bench's or a soak's run folders
        rows.append((path.parent.name, read_json(path)))
    if not rows:
        raise UnreadableRunFolder(f"{folder}: neither a run's folder (summary.json) nor a campaign's or bench's "
                             "(runs/*.json, */summary.json)")
    table = []
    for name, s in rows:
        segs = s.get("segments") or []
        rms = max((seg["slip_rms_error"] for seg in segs), default=None)
        verdict = s.get("verdict")
        mark = "-" if verdict is None else ('<span class="pass">pass</span>' if verdict["pass"]
                                            else '<span class="fail">FAIL</span>')
        table.append([_fmt(name), _fmt(s.get("result", "done")), _fmt(rms), _fmt(s.get("stop_distance_ratio")),
                      _fmt(s.get("missed_cycles")), mark])
    parts = [f"<h1>abs-hil {html.escape(folder.name)}: {len(rows)} runs</h1>",
             _table(table, ["run", "result", "worst slip RMS", "stop / ideal", "missed cycles", "verdict"])]
    for png in ("report.png", "compare.png"):
        if (folder / png).exists():
            data = base64.b64encode((folder / png).read_bytes()).decode()
            parts.append(f'<img alt="{png}" src="data:image/png;base64,{data}">')
    return _page(f"abs-hil {folder.name}", parts)


def write_report(folder: Path, out: Path | None = None) -> Path:
    """The page for `folder` (a run's, a campaign's or a bench's), written atomically."""
    from firmware_protocol.files import write_text_atomic
    if (folder / SUMMARY).exists():
        text = run_report(read_run_folder(folder))
    elif folder.is_dir():
        text = series_report(folder)
    else:
        raise UnreadableRunFolder(f"{folder}: not a folder")
    out = out or folder / REPORT_HTML
    write_text_atomic(out, text)
    return out
