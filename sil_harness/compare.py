"""`abs-hil compare`: the paper's controller against the usual baselines, same harness.

Every controller mode (NFFC+PD, PD alone, PID with anti-windup, the bang-bang relay) on
the same scenarios: the HIL experiment in lockstep on the rig curve, the SIL on the
paper's three roads at rig fidelity, a road change mid-brake, a plant mismatch and lost
commands. The runs go through `abs-hil campaign`'s engine (so they resume, and run on a
cluster with --cluster); the result is one table, printed and written as compare.md, and
a bar plot, compare.png. Figures are over the second half of each reference phase.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import yaml

from abs_hil.control.controller import CONTROLLER_MODES
from abs_hil.exitcodes import EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK, EXIT_UNAVAILABLE, EXIT_USAGE
from abs_hil.records.runs import default_run_dir
from firmware_protocol.files import write_text_atomic
from firmware_protocol.yamlconfig import ConfigError, load_yaml
from rig_sim.plant import check_params, is_param_file

from .campaign import run_campaign
from .campaign_report import table_rows
from .campaign_spec import Campaign, make_run

SIL_BASE = "configs/rig_sim.yaml"


@dataclass(frozen=True)
class Scenario:
    name: str
    kind: str                  # sil or experiment
    overrides: dict


SCENARIOS = (
    Scenario("HIL lockstep, rig curve", "experiment", {}),
    Scenario("SIL, the paper's three roads (rig fidelity)", "sil", {}),
    Scenario("HIL, rig curve to compact snow 4 m into the brake", "experiment",
             {"emulator.rig.road_after": "compact_snow", "emulator.rig.road_change_after_m": 4.0}),
    Scenario("HIL, plant mismatch: emulator on manual parameters", "experiment", {"emulator.rig.params": "manual"}),
    Scenario("HIL, 5 % of commands lost", "experiment", {"emulator.faults.drop_rx": 0.05}),
)
LABELS = {"nffc+pd": "NFFC+PD", "pd": "PD", "pid": "PID", "relay": "relay"}


def scenarios(params: str | None = None) -> tuple[Scenario, ...]:
    """The nominal scenarios, and with `params` (a parameter file, a fitted rig's, or a
    set's name) the HIL and the SIL on that plant beside them."""
    if params is None:
        return SCENARIOS
    name = Path(params).stem if is_param_file(params) else params
    return SCENARIOS + (
        Scenario(f"HIL lockstep, rig curve, plant {name}", "experiment", {"emulator.rig.params": params}),
        Scenario(f"SIL, the paper's three roads (rig fidelity), plant {name}", "sil", {"plant.params": params}))


def plan(sil_base: str = SIL_BASE, params: str | None = None) -> list:
    sil = load_yaml(sil_base)
    runs = []
    for scenario in scenarios(params):
        base = sil if scenario.kind == "sil" else {"hil": {}, "emulator": {}}
        key = "controller.mode" if scenario.kind == "sil" else "hil.controller.mode"
        for mode in CONTROLLER_MODES:
            runs.append(make_run(scenario.kind, base, {**scenario.overrides, key: mode}, scenario.name,
                                 f"compare: {scenario.name}, {mode}"))
    return runs


def table(out: Path, plan_scenarios: tuple[Scenario, ...] = SCENARIOS) -> list[dict]:
    """One row per scenario and controller, in the plan's order, from the campaign's table."""
    by_run = {(r["label"], r["controller"]): r for r in table_rows(out)}
    rows = []
    for scenario in plan_scenarios:
        for mode in CONTROLLER_MODES:
            r = by_run.get((scenario.name, mode))
            if r is not None:
                rows.append({"scenario": scenario.name, "controller": mode, "result": r["result"],
                             "slip_rms": r["slip_rms_mean"],
                             "pd_share": None if mode == "relay" else r["pd_share_mean"],
                             "chatter_nm": r["chatter_mean_nm"], "stop_distance_ratio": r["stop_distance_ratio"]})
    return rows


def verdicts(rows: list[dict]) -> list[str]:
    """Per scenario: is NFFC+PD best on slip RMS, and within 1 % of the best stop?"""
    lines = []
    for scenario in dict.fromkeys(r["scenario"] for r in rows):
        group = [r for r in rows if r["scenario"] == scenario and r["slip_rms"] is not None]
        nffc = next((r for r in group if r["controller"] == "nffc+pd"), None)
        if nffc is None or len(group) < 2:
            continue
        best_rms = min(group, key=lambda r: r["slip_rms"])
        stops = [r for r in group if r["stop_distance_ratio"] is not None]
        best_stop = min(stops, key=lambda r: r["stop_distance_ratio"]) if stops else None
        rms = ("best on slip RMS" if best_rms is nffc else
               f"not best on slip RMS: {LABELS[best_rms['controller']]} {best_rms['slip_rms']:.4f} "
               f"against {nffc['slip_rms']:.4f}")
        stop = ("" if best_stop is None or nffc["stop_distance_ratio"] is None else
                f"; stop {100 * (nffc['stop_distance_ratio'] / best_stop['stop_distance_ratio'] - 1):.2f} % above "
                f"the best ({LABELS[best_stop['controller']]})" if best_stop is not nffc else "; best stop")
        lines.append(f"{scenario}: NFFC+PD {rms}{stop}")
    return lines


def format_table(rows: list[dict]) -> str:
    def cell(v: float | None, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)
    lines = ["| scenario | controller | slip RMS | PD share | chatter [N m] | stop / ideal |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        result = "" if r["result"] in ("STOPPED", "done") else f" ({r['result'].split(';')[0]})"
        lines.append(f"| {r['scenario']} | {LABELS[r['controller']]}{result} | {cell(r['slip_rms'], '.4f')} | "
                     f"{cell(r['pd_share'], '.3f')} | {cell(r['chatter_nm'], '.2f')} | "
                     f"{cell(r['stop_distance_ratio'], '.4f')} |")
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    panels = (("slip_rms", "slip RMS error"), ("pd_share", "PD share"), ("chatter_nm", "chatter [N m]"),
              ("stop_distance_ratio", "stop distance / ideal"))
    names = list(dict.fromkeys(r["scenario"] for r in rows))
    fig, axes = plt.subplots(1, len(panels), figsize=(16, 4.5))
    width = 0.8 / len(CONTROLLER_MODES)
    for ax, (key, title) in zip(axes, panels, strict=True):
        for i, mode in enumerate(CONTROLLER_MODES):
            values = [next((r[key] for r in rows if r["scenario"] == n and r["controller"] == mode), None)
                      for n in names]
            ax.bar(np.arange(len(names)) + i * width, [np.nan if v is None else v for v in values], width,
                   label=LABELS[mode])
        if key in ("slip_rms", "chatter_nm"):
            ax.set_yscale("log")
        if key == "stop_distance_ratio":
            ax.set_ylim(0.99, 1.10)
        ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2, [f"S{i + 1}" for i in range(len(names))])
        ax.set_title(title, fontsize=9)
    axes[0].legend(fontsize=7)
    fig.suptitle("; ".join(f"S{i + 1}: {n}" for i, n in enumerate(names)), fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run_from_args(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else default_run_dir("compare")
    params = args.params
    if params is not None and is_param_file(params):
        params = str(Path(params).resolve())  # the workers' runs read it wherever they start
    plan_scenarios = scenarios(params)
    try:
        if params is not None:
            check_params(params)
        runs = plan(params=params)
    except (ConfigError, OSError, ValueError) as exc:
        print(f"abs-hil compare: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out.mkdir(parents=True, exist_ok=True)
    source = out / "compare-plan.yaml"
    write_text_atomic(source, yaml.safe_dump({"sil_base": SIL_BASE, "controllers": list(CONTROLLER_MODES),
                                              "scenarios": [{"name": s.name, "kind": s.kind, "overrides": s.overrides}
                                                            for s in plan_scenarios]}, sort_keys=False))
    try:
        result = run_campaign(Campaign("compare", "mixed", str(source), tuple(runs)), out, cluster=args.cluster,
                              workers=args.workers, progress=not args.quiet)
    except KeyboardInterrupt:
        print(f"abs-hil compare: interrupted; run it again with --out {out} to finish the rest", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:
        print(f"abs-hil compare: cannot reach the cluster {args.cluster}: {exc}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    rows = table(out, plan_scenarios)
    text = format_table(rows) + "\n\n" + "\n".join(verdicts(rows)) + "\n"
    write_text_atomic(out / "compare.md", text)
    plot(rows, out / "compare.png")
    print(text, end="")
    for run_id, why in result["failed"]:
        print(f"  failed {run_id}: {why}")
    print(f"compare folder: {out} (compare.md, compare.png, results.csv)")
    return EXIT_OK if not result["failed"] else EXIT_FAULT
