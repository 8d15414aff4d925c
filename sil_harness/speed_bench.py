"""`make bench-sil`: how fast the simulations run, and how a campaign scales on this machine.

speed: the paper scenario (SIL, paper fidelity), the SIL at rig fidelity and the lockstep
experiment in-process (simulate --experiment), each run --repeat times in this process
after one warm-up. Reported per simulated second: the CPU of the closed loop alone, and of
the whole run (setup, summary, and for the experiment its logger process), as multiples of
real time on one core.

campaign: --runs SIL runs of the paper scenario (initial speeds spread over 20 m/s ± 1 %,
so that each is a distinct run) through `abs-hil campaign`'s engine on a local Dask cluster,
first with 1 worker and then with 2, in one bench. Reported: wall time of the runs and the
speed-up, the engine's overhead per run (the workers' wall time not spent inside a run,
over the runs' own time), each worker's RSS after its first and its last run, and
throughput in simulated seconds per wall second per core.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from abs_hil.config import HilConfig
from abs_hil.runtime.rerun_options import RERUN_OFF
from abs_hil.series.bench import stamp
from rig_sim.config import EmulatorConfig

from . import simulate
from .campaign import run_campaign
from .campaign_spec import load_campaign
from .config import load
from .experiment import run_experiment


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _sil(config: str) -> Callable[[Path], tuple[float, float]]:
    cfg = load(config)

    def once(_folder: Path) -> tuple[float, float]:
        summary, _trace = simulate.run(cfg)
        return summary["duration_s"], summary["cpu_s"]
    return once


def _experiment(folder: Path) -> tuple[float, float]:
    summary = run_experiment(HilConfig(), EmulatorConfig(), folder, rerun=RERUN_OFF).summary
    if summary["result"] != "STOPPED":
        raise RuntimeError(f"the experiment did not stop: {summary['result']}")
    share = summary["cpu_share"]  # the process's, which includes the logger's drain thread here
    return summary["duration_s"], (share["loop"]["run"] - share["logger"]["run"]) * summary["duration_s"]


def speed(repeat: int) -> list[dict]:
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="bench-sil-") as tmp:
        for name, once in (("paper scenario, SIL paper fidelity", _sil("configs/paper_sim.yaml")),
                           ("paper scenario, SIL rig fidelity", _sil("configs/rig_sim.yaml")),
                           ("lockstep experiment in-process", _experiment)):
            once(Path(tmp) / "warm-up")
            loop, whole = [], []
            for n in range(repeat):
                cpu0, children0 = time.process_time(), _children_cpu_s()
                simulated_s, loop_cpu_s = once(Path(tmp) / f"{len(rows)}-{n}")
                whole_cpu_s = time.process_time() - cpu0 + _children_cpu_s() - children0
                loop.append(simulated_s / loop_cpu_s)
                whole.append(simulated_s / whole_cpu_s)
            rows.append({"scenario": name, "simulated_s": simulated_s, "runs": repeat,
                         "loop_x_real_time": round(statistics.median(loop), 1),
                         "whole_run_x_real_time": round(statistics.median(whole), 1),
                         "whole_run_x_real_time_min": round(min(whole), 1)})
    return rows


def campaign(runs: int) -> dict:
    speeds = [round(19.8 + 0.4 * i / max(runs - 1, 1), 6) for i in range(runs)]
    result: dict[int | str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        spec = Path(tmp) / "bench.yaml"
        base = str(Path("configs/paper_sim.yaml").resolve())
        spec.write_text(yaml.safe_dump({"name": "bench", "kind": "sil", "base": base,
                                        "grid": {"scenario.initial_speed_mps": speeds}}))
        plan = load_campaign(str(spec))
        for workers in (1, 2):
            out = Path(tmp) / f"workers-{workers}"
            done = run_campaign(plan, out, workers=workers, progress=False)
            records = [json.loads(p.read_text()) for p in (out / "runs").glob("*.json")]
            if done["failed"] or len(records) != runs:
                raise RuntimeError(f"{workers} worker(s): {len(records)} of {runs} runs, failed: {done['failed'][:3]}")
            run_wall = sum(r["worker"]["wall_s"] for r in records)
            simulated = sum(r["summary"]["duration_s"] for r in records)
            by_worker: dict[int, list] = {}
            for r in sorted(records, key=lambda r: r["worker"]["finished_unix_s"]):
                by_worker.setdefault(r["worker"]["pid"], []).append(r["worker"]["rss_mb"])
            result[workers] = {
                "wall_s": round(done["runs_wall_s"], 2),
                "run_wall_s_mean": round(run_wall / runs, 4),
                "overhead_per_run_s": round((done["runs_wall_s"] * workers - run_wall) / runs, 4),
                "overhead_share": round((done["runs_wall_s"] * workers - run_wall) / run_wall, 4),
                "rss_mb_first_last": {pid: (rss[0], rss[-1]) for pid, rss in by_worker.items()},
                "simulated_s_per_wall_s_per_core": round(simulated / done["runs_wall_s"] / workers, 1),
            }
    result["speedup"] = round(result[1]["wall_s"] / result[2]["wall_s"], 2)
    return result


def format_speed(rows: list[dict]) -> str:
    lines = ["CPU per simulated second, as multiples of real time on one core (median):",
             f"  {'scenario':38s} {'sim s':>6s} {'loop':>7s} {'whole run':>10s} {'(worst)':>8s}"]
    for r in rows:
        lines.append(f"  {r['scenario']:38s} {r['simulated_s']:6.2f} {r['loop_x_real_time']:6.1f}x "
                     f"{r['whole_run_x_real_time']:9.1f}x {r['whole_run_x_real_time_min']:7.1f}x")
    return "\n".join(lines)


def format_campaign(c: dict, runs: int) -> str:
    lines = [f"campaign of {runs} SIL runs of the paper scenario, local Dask cluster:"]
    for workers in (1, 2):
        w = c[workers]
        rss = "; ".join(f"{first:.0f} -> {last:.0f} MB ({100 * (last - first) / first:+.1f} %)"
                        for first, last in w["rss_mb_first_last"].values())
        lines.append(f"  {workers} worker{'s' if workers > 1 else ' '}: {w['wall_s']:7.2f} s, "
                     f"run {w['run_wall_s_mean'] * 1000:.0f} ms "
                     f"each, engine overhead {w['overhead_per_run_s'] * 1000:.1f} ms per run = "
                     f"{100 * w['overhead_share']:.1f} % of the run, "
                     f"{w['simulated_s_per_wall_s_per_core']:.0f} simulated s "
                     f"per wall s per core; worker RSS first -> last run: {rss}")
    lines.append(f"  speed-up 2 workers over 1: {c['speedup']:.2f}x")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench-sil", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=5, help="runs per scenario for the speed figures (default 5)")
    parser.add_argument("--runs", type=int, default=200, help="SIL runs of the campaign part (default 200)")
    parser.add_argument("--no-campaign", action="store_true", help="only the speed figures")
    parser.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    if args.repeat < 1 or args.runs < 2:
        parser.error("--repeat must be at least 1 and --runs at least 2")
    s = stamp()
    print(f"machine: {s['machine']}; {s['date']}, commit {s['commit']}")
    figures = {**s, "speed": speed(args.repeat)}
    print(format_speed(figures["speed"]), flush=True)
    if not args.no_campaign:
        figures["campaign"] = campaign(args.runs)
        print(format_campaign(figures["campaign"], args.runs))
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
