"""What the SIL harness plugs into abs_hil (entry points `abs_hil.simulators`).

The harness composes the controller with the rig's physics; abs_hil must not import the
emulator, so `abs-hil simulate`, `abs-hil campaign` and the ideal stop of a HIL summary
reach it through entry points.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any


def find(name: str) -> Callable[..., Any] | None:
    """The plugged-in callable, or None when the harness is not installed."""
    found = entry_points(group="abs_hil.simulators", name=name)
    return next(iter(found)).load() if found else None
