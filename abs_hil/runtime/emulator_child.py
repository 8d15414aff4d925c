"""rig-sim as a child process of `abs-hil run`, on the run's bus, writing its truth into the
run folder."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

from abs_hil.config import HilConfig
from abs_hil.runtime.dashboard import live_url
from abs_hil.runtime.rerun_options import RerunOptions
from firmware_protocol.bus import BusUnavailable
from firmware_protocol.process import NotReady, start_ready
from firmware_protocol.run_files import EMULATOR_LOG

RIG_SIM_EXIT_USAGE = 2  # rig-sim's exit code for a bad config or arguments (rig-sim --help)


class EmulatorConfigError(RuntimeError):
    """rig-sim refused the config it was given (emulator.config), with its one-line reason."""


class EmulatorProcess:
    """rig-sim as a child process on the run's bus, writing its truth into the run folder."""

    def __init__(self, cfg: HilConfig, run_dir: Path, rerun: RerunOptions):
        exe = shutil.which("rig-sim", path=os.path.dirname(sys.executable)) or shutil.which("rig-sim")
        cmd = [exe] if exe else [sys.executable, "-m", "rig_sim.cli"]
        # Its config: the HIL config's emulator sections, which already hold those of the file
        # emulator.config names (abs_hil/config.py load), passed as a file of their own.
        own = tempfile.NamedTemporaryFile("w", prefix="abs-hil-emulator-", suffix=".yaml", delete=False)
        with own:
            own.write(yaml.safe_dump(cfg.emulator.emulator_data(), sort_keys=False))
        cmd += ["--config", own.name, "--interface", cfg.bus.interface, "--channel", cfg.bus.channel,
                "--clock", cfg.emulator.clock, "--out", str(run_dir), "--stop-with-parent"]
        if cfg.bus.interface == "udp_multicast":  # host-local (hop_limit 0): buses differ by port too
            cmd += ["--port", str(cfg.bus.port)]
        # Lockstep has no deadlines: at FIFO, an emulator answering as fast as the loop asks
        # only takes a core from everything else (a realtime run beside one overran).
        if cfg.emulator.fifo_priority and cfg.emulator.clock == "realtime":
            cmd += ["--fifo", str(cfg.emulator.fifo_priority)]
        if cfg.emulator.cpu is not None:
            cmd += ["--cpu", str(cfg.emulator.cpu)]
        if rerun.mode != "off" and rerun.recording_id is not None:
            cmd += ["--rerun-recording-id", rerun.recording_id]
            url = live_url(rerun.mode, rerun.url)
            if url is not None:
                cmd += ["--rerun-url", url]
        # Its messages go to a file: a pipe that nobody drains would block it mid-run. Its own
        # session: a Ctrl-C at the terminal reaches the controller, which stops it after
        # the safe command, as a real rig's firmware would see it.
        self.log_path = run_dir / EMULATOR_LOG
        try:
            with open(self.log_path, "w") as log:
                self.proc = start_ready(cmd, stderr=log, new_session=True)
        except NotReady as exc:
            said = " ".join(f"{exc.output}\n{self.log_path.read_text()}".split()).replace(own.name, "emulator")
            if exc.returncode == RIG_SIM_EXIT_USAGE:
                raise EmulatorConfigError(f"the emulator refused its config: {said}") from None
            raise BusUnavailable(f"the emulator did not start: {said}") from None
        finally:
            os.unlink(own.name)  # read once rig-sim is ready, or not needed

    def stop(self) -> int:
        """Stop it (again: a no-op) and return its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return self.proc.returncode
