"""A run's own pass or fail: the `expect:` block of its config against its summary.

`Expectations` (abs_hil/config.py) is the block (every bound optional; an empty block expects nothing);
`judge(summary, expect)` is pure: each expectation with the figure, the bound and whether
it held. A figure the run cannot give (the ideal stop of a real rig, the missed cycles of
a SIL run) fails, saying why: an expectation is never passed by default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from abs_hil.config import Expectations
from abs_hil.endings import ending_of_summary


@dataclass(frozen=True)
class Check:
    name: str
    passed: bool
    figure: Any        # what the run gave (None: it could not be computed)
    bound: Any
    why: str = ""      # when it failed without a figure

    def as_dict(self) -> dict:
        return {"name": self.name, "pass": self.passed, "figure": self.figure, "bound": self.bound,
                **({"why": self.why} if self.why else {})}

    def text(self) -> str:
        if self.figure is None:
            return f"{self.name}: {self.why}"
        return f"{self.name} {_fmt(self.figure)} (bound {_fmt(self.bound)})"


def _fmt(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def _at_most(name: str, figure: float | None, bound: float, why: str) -> Check:
    if figure is None:
        return Check(name, False, None, bound, why)
    return Check(name, figure <= bound, figure, bound)


def checks(summary: dict, expect: Expectations) -> list[Check]:
    """Each expectation of `expect` against the summary, in the block's order."""
    out: list[Check] = []
    if expect.result is not None:
        ending = ending_of_summary(summary)
        if ending is None:
            out.append(Check("result", False, None, expect.result, "this kind of run has no ending (a SIL run)"))
        else:
            out.append(Check("result", ending.value == expect.result, ending.value, expect.result))
    segments = summary.get("segments") or []
    no_phases = "no reference phase was braked (the run ended before ABS)"
    if expect.slip_rms_max is not None:
        if not segments:
            out.append(Check("slip_rms", False, None, expect.slip_rms_max, no_phases))
        for seg in segments:
            if seg["road"] not in expect.slip_rms_max_by_phase:
                out.append(_at_most(f"slip_rms[{seg['road']}]", seg["slip_rms_error"], expect.slip_rms_max, ""))
    for phase, phase_bound in expect.slip_rms_max_by_phase.items():
        seg = next((s for s in segments if s["road"] == phase), None)
        out.append(_at_most(f"slip_rms[{phase}]", seg["slip_rms_error"] if seg else None, phase_bound,
                            f"the run has no phase {phase!r} (it has: "
                            f"{', '.join(s['road'] for s in segments) or 'none'})"))
    for key, name, bound in (("pd_share", "pd_share", expect.pd_share_max),
                             ("chatter_nm", "chatter_nm", expect.chatter_max_nm)):
        if bound is None:
            continue
        if not segments:
            out.append(Check(name, False, None, bound, no_phases))
        for seg in segments:
            out.append(_at_most(f"{name}[{seg['road']}]", seg[key], bound, "no brake torque in the phase"))
    if expect.stop_ratio_max is not None:
        ratio = summary.get("stop_distance_ratio")
        why = ("no ideal stop to compare with: " + str(summary.get("ideal_model") or "the run has no plant model")
               if summary.get("stop_distance_m") is not None else "the run did not stop")
        out.append(_at_most("stop_ratio", ratio, expect.stop_ratio_max, why))
    if expect.missed_per_1000_max is not None:
        cycles, missed = summary.get("cycles"), summary.get("missed_cycles")
        per_1000 = 1000.0 * missed / cycles if cycles and missed is not None else None
        out.append(_at_most("missed_per_1000", None if per_1000 is None else round(per_1000, 3),
                            expect.missed_per_1000_max, "the run counts no missed cycles (a SIL run has no link)"))
    if expect.faults_allowed is not None:
        kind = (summary.get("fault") or {}).get("kind")
        out.append(Check("fault", kind is None or kind in expect.faults_allowed, kind or "none",
                         list(expect.faults_allowed)))
    return out


def judge(summary: dict, expect: Expectations) -> dict | None:
    """summary.json's `verdict`: pass or fail and each check; None for an empty block."""
    if expect.empty:
        return None
    found = checks(summary, expect)
    return {"pass": all(c.passed for c in found), "checks": [c.as_dict() for c in found]}


def missed_expectations(summary: dict) -> bool:
    """True when the summary has a verdict and it failed (no expect: block: False)."""
    return (summary.get("verdict") or {}).get("pass", True) is False


def with_verdict(summary: dict, expect: Expectations) -> dict:
    """The summary with its `verdict` last, when the config expects anything."""
    verdict = judge(summary, expect)
    return summary if verdict is None else {**summary, "verdict": verdict}


def failed_text(verdict: dict) -> str:
    """The last line of a run whose expectations failed."""
    failed = [Check(c["name"], c["pass"], c["figure"], c["bound"], c.get("why", "")) for c in verdict["checks"]
              if not c["pass"]]
    return "expectations failed: " + "; ".join(c.text() for c in failed)
