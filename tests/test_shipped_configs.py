"""The shipped configs that say they are the built-in defaults are exactly those defaults.

`abs-hil run --help` says its default is configs/hil.yaml, and `rig-sim --help` that its own
is configs/emulator.yaml: a default changed in code and not in the file (or back) fails here,
naming the key.
"""

import dataclasses

import pytest

from abs_hil.config import HilConfig
from abs_hil.config import load as load_hil
from rig_sim.config import EmulatorConfig
from rig_sim.config import load as load_emulator

from helpers import ROOT


def differences(loaded, default, prefix=""):
    """Every key (dotted) whose value in the file differs from the built-in default."""
    found = []
    for f in dataclasses.fields(default):
        a, b = getattr(loaded, f.name), getattr(default, f.name)
        if dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b):
            found += differences(a, b, f"{prefix}{f.name}.")
        elif a != b:
            found.append(f"{prefix}{f.name}: file {a!r}, built-in {b!r}")
    return found


@pytest.mark.parametrize("path, load, default", [
    ("configs/hil.yaml", load_hil, HilConfig()),
    ("configs/emulator.yaml", load_emulator, EmulatorConfig()),
], ids=["hil.yaml", "emulator.yaml"])
def test_the_shipped_default_config_is_exactly_the_built_in_defaults(path, load, default):
    loaded = load(str(ROOT / path))
    assert differences(loaded, default) == []
    assert loaded == default


# docs/usage.md's figures for the default run, each a phrase of its text and the key of
# configs/hil.yaml it states: a default changed in the file and not in the doc fails here.
USAGE_DEFAULTS = (
    (r"(\d+) overrunning cycles in a row", "safety.max_overruns", int),
    (r"(\d+)\s+cycles without a usable reply", "safety.max_missed_replies", int),
    (r"fewer than (\d+) % of the last 500", "safety.min_reply_share", lambda s: int(s) / 100),
    (r"(\d+) ms\s+without `RigStatus`", "safety.status_timeout_s", lambda s: int(s) / 1000),
    (r"`sched_fifo_priority: (\d+)`", "realtime.sched_fifo_priority", int),
    (r"SCHED_FIFO (\d+) is the default", "realtime.sched_fifo_priority", int),
    (r"`cpu_dma_latency_us: (\d+)`", "realtime.cpu_dma_latency_us", int),
    (r"`slice_us: (\d+)`", "realtime.slice_us", int),
    (r"spins the road wheel up to (\d+) km/h", "experiment.spin_up_speed_kmh", float),
)


@pytest.mark.parametrize("phrase, key, parse", USAGE_DEFAULTS, ids=[key for _, key, _ in USAGE_DEFAULTS])
def test_the_defaults_usage_md_states_are_configs_hil_yaml(phrase, key, parse):
    import re

    import yaml
    text = " ".join((ROOT / "docs" / "usage.md").read_text().split()) + " " + \
        " ".join((ROOT / "README.md").read_text().split())
    found = re.findall(" ".join(phrase.split()).replace(r"\s+", " "), text)
    assert found, f"docs/usage.md no longer says {phrase!r}"
    value = yaml.safe_load((ROOT / "configs" / "hil.yaml").read_text())
    for part in key.split("."):
        value = value[part]
    assert {parse(f) for f in found} == {value}, key
