"""How a run ended, as data: run.json's and summary.json's `ending`, which the verdict's
`expect: result:` and replay judge. The line between an ending and a fault's kind is drawn
here once: a run with no fault STOPPED; the fault kinds `interrupted` and `timeout` are
endings of their own; every other kind is a FAULT (summary.json's `fault.kind` says which).
The exit code is another matter: a run a signal reached exits 3 whatever its ending
(docs/usage.md, exit codes)."""

from __future__ import annotations

from enum import Enum


class Ending(Enum):
    STOPPED = "STOPPED"            # the rig reported STOPPED: the experiment's end
    FAULT = "FAULT"                # the supervisor stopped it (summary.json's fault.kind says why)
    INTERRUPTED = "INTERRUPTED"    # a signal: Ctrl-C, SIGTERM, SIGHUP
    TIMEOUT = "TIMEOUT"            # no STOPPED within the experiment's max duration


ENDINGS = tuple(e.value for e in Ending)
# The fault kinds (abs_hil/safety/supervisor.py's FaultKind values) that are endings of their own.
_OWN_ENDING = {"interrupted": Ending.INTERRUPTED, "timeout": Ending.TIMEOUT}


def ending_of(fault_kind: str | None) -> Ending:
    """The ending of a run whose fault is of this kind (None: no fault)."""
    if fault_kind is None:
        return Ending.STOPPED
    return _OWN_ENDING.get(fault_kind, Ending.FAULT)


def ending_of_summary(summary: dict) -> Ending | None:
    """A summary's ending: its `ending` field, or for a run folder written before it had one,
    from its fault; None for a summary without either (a SIL run's)."""
    if "ending" in summary:
        return Ending(summary["ending"])
    if "fault" in summary:
        return ending_of((summary["fault"] or {}).get("kind"))
    return None
