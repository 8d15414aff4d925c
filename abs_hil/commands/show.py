"""`abs-hil show DIR`: a finished run's recording in the Rerun viewer."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from abs_hil.commands.options import Commands
from abs_hil.exitcodes import EXIT_UNAVAILABLE, EXIT_USAGE
from abs_hil.runtime.rerun_options import VIEWER_GRPC_PORT, VIEWER_WEB_PORT, web_viewer_url
from firmware_protocol.run_files import RUN_RRD, TRUTH_RRD


def add_parser(sub: Commands) -> None:
    show = sub.add_parser("show", help="open a finished run's recording (run.rrd) in the Rerun viewer",
                          description="Opens DIR/run.rrd in the desktop viewer, or with --web serves the web "
                                      "viewer on 127.0.0.1 and prints its URL.")
    show.add_argument("run_dir", metavar="DIR")
    show.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 instead")
    show.add_argument("--web-port", type=int, default=VIEWER_WEB_PORT,
                      help=f"web viewer port (default {VIEWER_WEB_PORT})")
    show.add_argument("--grpc-port", type=int, default=VIEWER_GRPC_PORT,
                      help=f"its gRPC port (default {VIEWER_GRPC_PORT})")
    show.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from abs_hil.runtime.dashboard import rerun_cli
    rrd = Path(args.run_dir) / RUN_RRD
    if not rrd.exists():
        print(f"abs-hil show: {rrd} not found (runs record it unless --rerun off)", file=sys.stderr)
        return EXIT_USAGE
    viewer_binary = rerun_cli()
    if viewer_binary is None:
        print("abs-hil show: no rerun viewer binary in this environment (rerun-sdk installs one)", file=sys.stderr)
        return EXIT_UNAVAILABLE
    truth = rrd.with_name(TRUTH_RRD)  # there only if the end-of-run merge failed: opened alongside
    cmd = [viewer_binary, str(rrd), *([str(truth)] if truth.exists() else [])]
    if args.web:
        cmd += ["--serve-web", "--bind", "127.0.0.1", "--port", str(args.grpc_port),
                "--web-viewer-port", str(args.web_port)]
        print(f"web viewer: {web_viewer_url(args.web_port, args.grpc_port)} (Ctrl-C to stop)", flush=True)
    import signal
    import subprocess
    viewer = subprocess.Popen(cmd)
    # Whatever stops us (Ctrl-C, SIGTERM from a test) stops the viewer too.
    signal.signal(signal.SIGTERM, lambda *_: viewer.terminate())
    try:
        return viewer.wait()
    except KeyboardInterrupt:
        viewer.terminate()
        return viewer.wait()
