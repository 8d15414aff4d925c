"""`abs-hil campaign`: many runs on Dask distributed, their table, and a report.

The embedded default starts a local cluster (one single-threaded worker process per
core); `--cluster ADDRESS` sends the same runs to a running scheduler. Each finished run
is written at once to DIR/runs/<id>.json, so an interrupted campaign, run again, skips
what is done and runs the rest; a worker that dies is survived (the scheduler gives its
run to another), and the table says how many runs that happened to.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from abs_hil.analysis.junit import Case, cases_of_run, write_junit
from abs_hil.analysis.verdict import missed_expectations
from abs_hil.exitcodes import EXIT_EXPECTATIONS, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK, EXIT_UNAVAILABLE, EXIT_USAGE
from abs_hil.records.runs import default_run_dir
from firmware_protocol.files import write_text_atomic
from firmware_protocol.yamlconfig import ConfigError

from .campaign_report import run_records, write_report, write_table
from .campaign_run import run_on_worker
from .campaign_spec import MAX_RUNS, Campaign, load_campaign

if TYPE_CHECKING:  # Dask and tqdm load only when a campaign runs
    from dask.distributed import Client
    from tqdm import tqdm


def run_from_args(args: argparse.Namespace) -> int:
    if args.report:
        try:
            rows = write_report(Path(args.report))
        except (OSError, ValueError) as exc:
            print(f"abs-hil campaign: {exc}", file=sys.stderr)
            return EXIT_USAGE
        print(f"report of {rows} runs: {Path(args.report) / 'report.png'}")
        return EXIT_OK
    if not args.campaign:
        print("abs-hil campaign: give a campaign file, or --report DIR", file=sys.stderr)
        return EXIT_USAGE
    try:
        campaign = load_campaign(args.campaign, args.max_runs or MAX_RUNS, args.set)
    except ConfigError as exc:
        print(f"abs-hil campaign: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out = Path(args.out) if args.out else default_run_dir(f"campaign-{campaign.name}")
    try:
        result = run_campaign(campaign, out, cluster=args.cluster, workers=args.workers, progress=not args.quiet)
    except KeyboardInterrupt:
        print(f"abs-hil campaign: interrupted; the runs already done are in {out / 'runs'}, run it again to "
              "finish the rest", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:
        print(f"abs-hil campaign: cannot reach the cluster {args.cluster}: {exc}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    print(f"{result['done']} of {result['runs']} runs done ({result['skipped']} from before), "
          f"{len(result['failed'])} failed, {result['retried']} retried after a worker was lost; "
          f"{result['wall_s']:.1f} s on {result['workers']} workers")
    for run_id, why in result["failed"]:
        print(f"  failed {run_id}: {why}")
    print(f"campaign folder: {out}")
    unmet = _unmet_expectations(out)
    if getattr(args, "junit", None):
        write_junit(Path(args.junit), f"abs-hil campaign {campaign.name}", campaign_cases(out, result["failed"]))
    if result["failed"]:
        return EXIT_FAULT
    if unmet:
        print(f"abs-hil campaign: {len(unmet)} runs failed their expectations: {', '.join(unmet[:5])}"
              f"{' ...' if len(unmet) > 5 else ''}", file=sys.stderr)
        return EXIT_EXPECTATIONS
    return EXIT_OK


def _run_name(record: dict) -> str:
    overrides = ", ".join(f"{k}={v}" for k, v in record["overrides"].items())
    return f"{record['label'] or record['id']} ({overrides or 'base'})"


def _unmet_expectations(out: Path) -> list[str]:
    return [_run_name(r) for r in run_records(out) if missed_expectations(r["summary"])]


def campaign_cases(out: Path, failed: list[tuple[str, str]]) -> list[Case]:
    """A case per run and expectation of the campaign folder, and one per run that failed."""
    cases = [c for record in run_records(out) for c in cases_of_run(_run_name(record), record["summary"])]
    return cases + [Case(run_id, "run", why) for run_id, why in failed]


def run_campaign(campaign: Campaign, out: Path, cluster: str | None = None, workers: int | None = None,
                 progress: bool = True) -> dict:
    from dask.distributed import Client, LocalCluster, as_completed
    logging.getLogger("distributed").setLevel(logging.WARNING)  # its start and stop chatter

    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(campaign.source, out / "campaign.yaml")
    todo = [r for r in campaign.runs if not (runs_dir / f"{r.id}.json").exists()]
    local = None
    if cluster is None:
        local = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                             host="127.0.0.1", dashboard_address=None)
    client = Client(local if local is not None else cluster, timeout="10s")
    start = time.monotonic()
    failed: list[tuple[str, str]] = []
    retried: list[str] = []
    try:
        n_workers = len(client.scheduler_info()["workers"])
        futures = {client.submit(run_on_worker, r.kind, r.data, key=f"run-{r.id}", pure=False): r for r in todo}
        ids_by_key = {f.key: run.id for f, run in futures.items()}
        bar = _progress(len(campaign.runs), len(campaign.runs) - len(todo)) if progress else None
        for future in as_completed(futures):
            # Once nothing here holds its future, the worker drops the result: its memory
            # stays flat over any number of runs.
            run = futures.pop(future)
            try:
                result = future.result()
            except Exception as exc:  # a run that fails is reported with its reason, the rest go on
                failed.append((run.id, f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"))
            else:
                record = {"id": run.id, "label": run.label, "kind": run.kind, "overrides": run.overrides,
                          "summary": result["summary"], "worker": result["worker"]}
                write_text_atomic(runs_dir / f"{run.id}.json", json.dumps(record, indent=1, default=str) + "\n")
            if bar is not None:
                bar.update(1)
                left = bar.total - bar.n
                bar.set_postfix(failed=len(failed), running=min(left, n_workers))
        runs_wall_s = time.monotonic() - start
        retried = _retried(client, ids_by_key)
        if bar is not None:
            bar.close()
    finally:
        client.close()
        if local is not None:
            local.close()
    _note_retried(out, retried)
    write_table(out)
    write_report(out)
    return {"runs": len(campaign.runs), "done": len(list(runs_dir.glob("*.json"))),
            "skipped": len(campaign.runs) - len(todo), "failed": failed, "retried": len(retried),
            "wall_s": time.monotonic() - start, "runs_wall_s": runs_wall_s, "workers": n_workers}


def _retried(client: Client, ids_by_key: dict) -> list[str]:  # Dask key -> run id
    """The runs the scheduler gave to another worker because theirs died: the tasks it
    was processing when the scheduler logged its unexpected removal."""
    lost: set[str] = set()
    for _t, event in client.get_events("all"):
        if isinstance(event, dict) and event.get("action") == "remove-worker" and not event.get("expected"):
            lost |= set(event.get("processing-tasks", ()))
    return sorted(ids_by_key[key] for key in lost if key in ids_by_key)


def _note_retried(out: Path, retried: list[str]) -> None:
    """retried.json accumulates over runs of the same campaign folder."""
    path = out / "retried.json"
    before = json.loads(path.read_text())["runs"] if path.exists() else []
    runs = sorted(set(before) | set(retried))
    write_text_atomic(path, json.dumps({"retried": len(runs), "runs": runs}) + "\n")


class PlainProgress:
    """The progress of a campaign where stderr is no terminal (a CI log, a file): a plain
    line at most every `every_s` seconds and at the end, never a carriage return."""

    def __init__(self, total: int, done: int, every_s: float = 5.0, stream: TextIO = sys.stderr) -> None:
        self.total, self.n, self.every_s, self.stream = total, done, every_s, stream
        self.start = self._last = time.monotonic()
        self.postfix: dict[str, object] = {}

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.monotonic()
        if now - self._last >= self.every_s or self.n >= self.total:
            self._last = now
            self._line(now)

    def set_postfix(self, **values: object) -> None:
        self.postfix = values

    def close(self) -> None:
        pass

    def _line(self, now: float) -> None:
        extra = "".join(f", {k} {v}" for k, v in self.postfix.items())
        print(f"campaign: {self.n}/{self.total} runs{extra}, {now - self.start:.0f} s", file=self.stream, flush=True)


def _progress(total: int, done: int) -> tqdm | PlainProgress:
    """tqdm's bar on a terminal; plain lines elsewhere."""
    if not sys.stderr.isatty():
        return PlainProgress(total, done)
    from tqdm import tqdm
    return tqdm(total=total, initial=done, unit="run", file=sys.stderr, smoothing=0.1,
                bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} runs [{elapsed}<{remaining}{postfix}]")
