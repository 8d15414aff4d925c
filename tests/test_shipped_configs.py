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
