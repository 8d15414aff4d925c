"""The rig experiment of `abs-hil run`, in one process: the HIL loop and the emulator's
firmware on python-can's in-process `virtual` bus, the emulator in lockstep.

Same code on both sides as a lockstep HIL run; only the transport differs (a virtual bus
between two threads instead of the host-local multicast bus (hop_limit 0) between two processes), so both must give
the same trajectory and the same commands.
"""

from __future__ import annotations

import dataclasses
import os
import threading
from pathlib import Path

from abs_hil import hil
from abs_hil.config import HilConfig
from abs_hil.logs import quiet
from firmware_protocol.bus import BusConfig
from rig_sim.config import EmulatorConfig
from rig_sim.emulator import Emulator


class EmulatorThread:
    def __init__(self, config: EmulatorConfig, run_dir: Path):
        self.ready = threading.Event()
        self.emulator = Emulator(config, run_dir, on_ready=lambda _line: self.ready.set())
        self.rc: int | None = None
        self.thread = threading.Thread(target=self._run, name="rig-sim", daemon=True)
        self.thread.start()
        if not self.ready.wait(10):
            raise RuntimeError("the in-process emulator did not start")

    def _run(self) -> None:
        self.rc = self.emulator.run()

    def stop(self) -> int | None:
        self.emulator.request_stop()
        self.thread.join(10)
        return self.rc


def run_experiment(cfg: HilConfig, emulator_config: EmulatorConfig, run_dir: Path, rerun: dict | None = None) -> int:
    bus = BusConfig(interface="virtual", channel=f"sil-{os.getpid()}-{id(run_dir)}")
    cfg = dataclasses.replace(cfg, bus=bus, status_line=False,
                              emulator=dataclasses.replace(cfg.emulator, start=False, clock="lockstep"))
    emulator = EmulatorThread(dataclasses.replace(emulator_config, bus=bus, clock="lockstep"), run_dir)
    with quiet(hil.LOG):
        return hil.run(cfg, run_dir, emulator=emulator, rerun=rerun)
