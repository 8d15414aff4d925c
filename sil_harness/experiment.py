"""The rig experiment of `abs-hil run` in one process: the HIL loop and the emulator's
firmware in one thread on the `inline` bus (inline_bus.py), the emulator in lockstep, and
the telemetry logger's drain in a second thread (abs_hil/runtime/telemetry.py).

Same code on both sides as a lockstep HIL run; only the transport differs: each
BrakeCommand the loop sends is handed to the emulator, which answers it before send()
returns, instead of crossing the host-local bus to another
process. Both must give the same trajectory and the same commands.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import can

from abs_hil.config import HilConfig
from abs_hil.logs import quiet
from abs_hil.runtime import hil
from abs_hil.runtime.rerun_options import RerunOptions
from abs_hil.safety.arming import clear
from firmware_protocol.bus import INLINE_INTERFACE, BusConfig
from rig_sim.config import EmulatorConfig
from rig_sim.emulator import Emulator

from .inline_bus import InlineBus

INLINE_REPLY_TIMEOUT_S = 0.002  # the reply is queued before send() returns, or it is lost


class InlineEmulator:
    """The emulator served frame by frame from the loop's own send() calls."""

    def __init__(self, config: EmulatorConfig, run_dir: Path):
        self.emulator = Emulator(config, run_dir, on_ready=lambda _line: None)
        self.emulator.open()
        bus = self.emulator.bus
        assert isinstance(bus, InlineBus)  # the config's interface is INLINE_INTERFACE
        self.bus = bus
        bus.on_message = self._on_message
        self._open = True

    def _on_message(self, msg: can.Message) -> None:
        if self.emulator.on_lockstep_frame(msg):
            self.bus.on_message = None  # its run is over: later frames go unanswered

    def stop(self) -> int:
        if self._open:
            self._open = False
            self.emulator.close()
        return 0


def run_experiment(cfg: HilConfig, emulator_config: EmulatorConfig, run_dir: Path,
                   rerun: RerunOptions | None = None) -> hil.RunOutcome:
    bus = BusConfig(interface=INLINE_INTERFACE, channel=f"sil-{os.getpid()}-{id(run_dir)}")
    cfg = dataclasses.replace(cfg, bus=bus, status_line=False,
                              emulator=dataclasses.replace(cfg.emulator, start=False, clock="lockstep",
                                                           lockstep_reply_timeout_s=INLINE_REPLY_TIMEOUT_S))
    emulator = InlineEmulator(dataclasses.replace(emulator_config, bus=bus, clock="lockstep"), run_dir)
    with quiet(hil.LOG):
        # The in-process bus reaches nothing: the gate clears it unarmed (and refuses a config
        # that says it drives a real rig, require_arm).
        return hil.run(clear(cfg, False, "the in-process experiment's config"), run_dir, emulator=emulator,
                       rerun=rerun, telemetry_in_process=True)
