"""`abs-hil campaign`: its parser here, its work in the SIL harness (entry point abs_hil.simulators:campaign)."""

from __future__ import annotations

import argparse

from abs_hil.commands.options import Commands, add_cluster, add_junit, add_out, plugin, whole
from abs_hil.exitcodes import EXIT_EXPECTATIONS, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK, EXIT_UNAVAILABLE, EXIT_USAGE
from firmware_protocol.yamlconfig import add_set_option


def add_parser(sub: Commands) -> None:
    camp = sub.add_parser(
        "campaign", help="many SIL or lockstep-experiment runs on Dask distributed: a table and a report",
        description="Runs every run of CAMPAIGN.yaml (a grid and/or a list of overrides of one base config; "
                    "configs/campaigns/ has examples) on a local Dask cluster with one worker per core, or with "
                    "--cluster on a running scheduler. Writes each run's summary as it finishes to DIR/runs/, "
                    "then DIR/results.csv, results.parquet and report.png; run it again on the same DIR to "
                    f"finish an interrupted campaign. Exit {EXIT_OK} when every run succeeded, "
                    f"{EXIT_EXPECTATIONS} when they all ran but some failed their expectations, {EXIT_FAULT} if any "
                    f"failed, {EXIT_USAGE} for a bad campaign file, {EXIT_INTERRUPTED} when interrupted, "
                    f"{EXIT_UNAVAILABLE} when the cluster cannot be reached.")
    camp.add_argument("campaign", nargs="?", metavar="CAMPAIGN.yaml")
    add_set_option(camp, help="change one key of the campaign's base config (an experiment's keys start with "
                              "hil. or emulator., as in the file's own runs); the listed runs and the grid's axes "
                              "win over it; repeatable")
    add_out(camp, "campaign")
    add_junit(camp)
    add_cluster(camp)
    camp.add_argument("--report", default=None, metavar="DIR", help="only redraw DIR/report.png from its table")
    camp.add_argument("--max-runs", type=whole(1), default=None, metavar="N",
                      help="refuse a campaign of more runs than this, counted before anything is built (default "
                           "100000, the harness's MAX_RUNS)")
    camp.add_argument("--quiet", action="store_true", help="no progress bar")
    camp.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    return plugin("campaign")(args)
