"""The emulator's config that a HIL config's `emulator:` gives (abs_hil/config.py): its
sections checked by rig-sim's own schema, for the in-process experiment and campaigns,
and for `abs-hil` before anything starts (entry point `emulator_config`)."""

from __future__ import annotations

from typing import Any

from abs_hil.config import HilConfig
from firmware_protocol.yamlconfig import build, load_with_sets, merged
from rig_sim.config import EmulatorConfig


def emulator_config(cfg: HilConfig, source: str, below: dict[str, Any] | None = None) -> EmulatorConfig:
    """The emulator's config: the HIL config's emulator sections over `below` (a campaign's
    `emulator:` data), over rig-sim's defaults. ConfigError names the key, as
    emulator.rig.params."""
    return build(EmulatorConfig, merged(below or {}, cfg.emulator.emulator_data()), source, "emulator")


def check(cfg: HilConfig, source: str) -> None:
    """ConfigError in one line unless rig-sim takes the HIL config's emulator sections: the
    file emulator.config names first, so that its own errors name it."""
    if cfg.emulator.config:
        load_with_sets(EmulatorConfig, cfg.emulator.config)
    emulator_config(cfg, source)
