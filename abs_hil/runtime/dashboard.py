"""The live Rerun dashboard: a blueprint and batched time series, fed by the logger process.

The loop never calls Rerun: the telemetry logger (abs_hil/runtime/logger.py) hands each 50 ms
batch of trace rows to `Dashboard.send`, which sends one `send_columns` per series
(fresh arrays, since Rerun keeps references to what it is given). The emulator logs its
truth into the same recording (its id is passed to rig-sim) as truth.rrd and to the same
viewer; at the end `merge_truth` folds truth.rrd into run.rrd.
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from abs_hil.records.rows import CONTROL_FIELDS, NFFC_FIELDS
from abs_hil.runtime.rerun_options import VIEWER_GRPC_PORT, VIEWER_GRPC_URL, VIEWER_WEB_PORT, web_viewer_url
from firmware_protocol.recording import Streams
from firmware_protocol.run_files import RUN_RRD, TRUTH_RRD

LOG = logging.getLogger(__name__)

# entity -> (trace field, scale): fields of the HIL and SIL row types (abs_hil.records.rows).
SERIES = {
    "slip/estimated": ("slip_est", 1.0),
    "slip/true": ("slip_true", 1.0),
    "slip/reference": ("slip_ref", 1.0),
    "speed/road_kmh": ("road_speed_mps", 3.6),
    "speed/road_true_kmh": ("road_speed_true_mps", 3.6),
    "speed/wheel_kmh": ("wheel_speed_mps", 3.6),
    **{f"control/{name}": (name, 1.0) for name in CONTROL_FIELDS if name.startswith("tau")},
    "control/brake_duty": ("brake_duty", 1.0),
    "control/brake_torque_nm": ("brake_torque_nm", 1.0),
    "phase_plane/e": ("e", 1.0),
    "phase_plane/e_dot": ("e_dot", 1.0),
    "health/wake_lateness_us": ("lateness_us", 1.0),
    "health/round_trip_us": ("rtt_us", 1.0),
    "health/compute_us": ("compute_us", 1.0),
    "health/missed_cycles": ("missed_cycles", 1.0),
    "health/rejected_frames": ("bad_frames", 1.0),
    **{f"nffc/centre/{name[4:]}": (name, 1.0) for name in NFFC_FIELDS if name.startswith("mf_c")},
    **{f"nffc/width/{name[8:]}": (name, 1.0) for name in NFFC_FIELDS if name.startswith("mf_sigma")},
    **{f"nffc/weight/{name}": (name, 1.0) for name in NFFC_FIELDS if name.startswith("f")},
}


def live_url(mode: str, url: str | None) -> str | None:
    """Where a mode streams live, besides run.rrd: None for save (and spawn without a display)."""
    if mode == "connect":
        return url
    if mode == "serve" or (mode == "spawn" and _display()):
        return VIEWER_GRPC_URL
    return None


def viewer_warning(mode: str, clock: str, loop_under_fifo: bool) -> str | None:
    """What to tell a user who opens a viewer on the loop's own machine, the loop at normal
    priority (not asked for SCHED_FIFO, or refused it)."""
    if mode in ("serve", "spawn") and clock == "realtime" and not loop_under_fifo:
        return ("dashboard: the viewer shares this machine's cores with the loop at normal priority; "
                "on 2 cores a browser without a GPU made the loop miss 4-21 % of its cycles "
                "(docs/usage.md); realtime.sched_fifo_priority with root, CAP_SYS_NICE or an rtprio "
                "limit keeps it on time")
    return None


def _display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def blueprint(window_s: float = 5.0) -> Any:  # rerun.blueprint.Blueprint, imported when used
    import rerun.blueprint as rrb

    recent = rrb.VisibleTimeRange("time", start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s),
                                  end=rrb.TimeRangeBoundary.cursor_relative())

    def series(origin: str, name: str) -> Any:
        return rrb.TimeSeriesView(origin=origin, name=name, time_ranges=recent)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(series("slip", "Slip and reference (Fig. 5)"),
                         series("speed", "Road and wheel speed [km/h]"),
                         series("control", "Control: tau_c, tau_n, tau, brake (Fig. 6)")),
            rrb.Vertical(rrb.Spatial2DView(origin="phase_plane_xy", name="Error phase plane e, de/dt (Fig. 7)",
                                           time_ranges=recent),
                         series("nffc/centre", "NFFC MF centres (Figs. 9-10)"),
                         series("nffc/width", "NFFC MF widths"),
                         series("nffc/weight", "NFFC weights f_ij")),
            rrb.Vertical(series("health", "Loop health"),
                         series("rig", "Rig truth (emulator): applied duties, state"),
                         rrb.TextLogView(origin="events", name="States and faults")),
        ),
        collapse_panels=True,
    )


class Dashboard:
    """One recording: sinks per mode, the blueprint, then batches of trace columns.

    Two streams of it: run.rrd gets every row, a live viewer one row in recording.LIVE_EVERY
    (100 a second). A software-rendered web viewer on the run's two cores took 1.4 cores
    drawing every cycle, and the loop missed a fifth of its cycles.
    """

    def __init__(self, mode: str, run_dir: Path, url: str | None = None, thresholds_kmh: dict | None = None,
                 sliding_slope_per_s: float | None = None, recording_id: str | None = None):
        import rerun as rr

        self.rr = rr
        self.path = run_dir / RUN_RRD
        self.viewer = None    # a desktop viewer stays open after the run
        self.serving = None   # a web viewer server stops with the run
        self.thresholds_kmh = thresholds_kmh or {}
        self.slope = sliding_slope_per_s
        if mode == "serve":
            self.serving = _serve_web()
        elif mode == "spawn":
            self.viewer = _spawn_viewer()
        layout = blueprint()
        self.streams = Streams(rr, recording_id, self.path, live_url(mode, url), layout)
        for rec, _ in self.streams:
            rr.send_blueprint(layout, recording=rec)
            if sliding_slope_per_s:
                # Fig. 7's sliding line Sp = de/dt + w e = 0, in the view's units (de/dt / 100).
                e = np.array([-0.05, 0.3])
                rr.log("phase_plane_xy/sp_line",
                       rr.LineStrips2D([np.column_stack([e, -sliding_slope_per_s * e / 100.0])], labels=["Sp = 0"]),
                       static=True, recording=rec)
        self.rows = 0  # rows sent so far: the live stream keeps those at multiples of its step
        self._last_phase = None
        self._last_fw = None

    def send(self, cols: dict[str, np.ndarray]) -> None:
        t = np.asarray(cols["t_s"], dtype=np.float64)
        n = len(t)
        if n == 0:
            return
        for rec, step in self.streams:
            keep = Streams.kept(step, self.rows)
            self._send(rec, t[keep].copy(), {name: np.asarray(v)[keep] for name, v in cols.items()})
        self.rows += n
        self._events(t, cols)

    def _send(self, rec: Any, t: np.ndarray, cols: dict) -> None:
        rr = self.rr
        if len(t) == 0:
            return
        index = [rr.TimeColumn("time", duration=t)]
        for entity, (name, scale) in SERIES.items():
            if name in cols:
                values = np.asarray(cols[name], dtype=np.float64) * scale
                rr.send_columns(entity, indexes=index, columns=rr.Scalars.columns(scalars=values.copy()),
                                recording=rec)
        for label, kmh in self.thresholds_kmh.items():
            rr.send_columns(f"speed/{label}", indexes=index,
                            columns=rr.Scalars.columns(scalars=np.full(len(t), kmh)), recording=rec)
        if "e" in cols and "e_dot" in cols:
            xy = np.column_stack([np.asarray(cols["e"], float), np.asarray(cols["e_dot"], float) / 100.0])
            rr.send_columns("phase_plane_xy/error", indexes=index,
                            columns=rr.Points2D.columns(positions=xy.copy()), recording=rec)

    def _events(self, t: np.ndarray, cols: dict) -> None:
        for key, attr in (("phase", "_last_phase"), ("fw_state", "_last_fw")):
            if key not in cols:
                continue
            for i, value in enumerate(cols[key]):
                if value != getattr(self, attr):
                    setattr(self, attr, value)
                    self.event(float(t[i]), f"{key} -> {value}", "ERROR" if value in ("FAULT", "SAFE") else "INFO")

    def event(self, t_s: float, text: str, level: str = "INFO") -> None:
        for rec, _ in self.streams:
            self.rr.set_time("time", duration=t_s, recording=rec)
            self.rr.log("events", self.rr.TextLog(text, level=level), recording=rec)

    def close(self) -> None:
        self.streams.close(LOG, "dashboard")
        if self.serving is not None:
            self.serving.terminate()  # the run is over: `abs-hil show DIR --web` serves run.rrd
            try:
                self.serving.wait(5)
            except subprocess.TimeoutExpired:  # it can ignore SIGTERM while a browser is connected
                self.serving.kill()
                self.serving.wait()


def rerun_cli() -> str | None:
    """The viewer binary itself: the `rerun` script in bin/ is a wrapper that starts it as
    a child, so stopping the wrapper would leave the viewer running."""
    try:
        import rerun_cli  # rerun-sdk's viewer binary
        binary = Path(rerun_cli.__file__).with_name("rerun")
        if binary.exists():
            return str(binary)
    except ImportError:
        pass
    return shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")


def merge_truth(run_dir: Path) -> None:
    """Fold the emulator's truth.rrd into run.rrd (one recording id, so one recording):
    through run.rrd.part, so a failed merge leaves both files as they were."""
    truth, run = run_dir / TRUTH_RRD, run_dir / RUN_RRD
    if not truth.exists() or not run.exists():
        return
    part = run_dir / "run.rrd.part"
    cli = rerun_cli()
    if cli is None:
        LOG.warning("dashboard: the emulator's truth stays in truth.rrd (no rerun binary to merge it)")
        return
    result = subprocess.run([cli, "rrd", "merge", str(run), str(truth), "-o", str(part)],
                            capture_output=True, text=True)
    if result.returncode != 0 or not part.exists():
        part.unlink(missing_ok=True)
        LOG.warning("dashboard: the emulator's truth stays in truth.rrd (merge failed: %s)",
                    (result.stderr.strip().splitlines() or ["no message"])[-1])
        return
    part.replace(run)
    truth.unlink()


def _serve_web(grpc_port: int = VIEWER_GRPC_PORT, web_port: int = VIEWER_WEB_PORT) -> subprocess.Popen:
    """The viewer's own gRPC and web servers, bound to 127.0.0.1 only (VIEWER_GRPC_URL)."""
    cli = rerun_cli()
    if cli is None:
        raise FileNotFoundError("no rerun viewer binary in this environment (rerun-sdk installs one)")
    proc = subprocess.Popen([cli, "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port),
                             "--web-viewer-port", str(web_port), "--expect-data-soon"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            preexec_fn=lambda: os.nice(10))  # yields to the loop, as the logger does
    LOG.info("dashboard: %s", web_viewer_url(web_port, grpc_port))
    time.sleep(1.0)  # let it bind before the SDK connects (it waits otherwise)
    return proc


def _spawn_viewer() -> subprocess.Popen | None:
    if not _display():
        LOG.info("dashboard: no display for the desktop viewer; recording to run.rrd only "
            "(open it later with 'abs-hil show DIR')")
        return None
    cli = rerun_cli()
    if cli is None:  # the recording needs only the SDK: keep it
        LOG.info("dashboard: no rerun viewer binary in this environment; recording to run.rrd only")
        return None
    return subprocess.Popen([cli, "--port", str(VIEWER_GRPC_PORT), "--expect-data-soon"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
