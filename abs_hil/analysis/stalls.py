"""Whether a stall of the machine, not the loop, ended a run: the loop's worst wake-up, the
window a fault's cause must lie in, and the skipped-cycle correction they share (summary.json's
`max_wake_lateness_ms`, `external_stall`, `machine_stall`)."""

from __future__ import annotations

import numpy as np

from abs_hil.config import HilConfig
from abs_hil.safety.supervisor import REPLY_WINDOW_CYCLES, FaultKind
from firmware_protocol.codec import RIG_STATUS
from firmware_protocol.contract import WATCHDOG_TIMEOUT_S


def skipped_before(k: np.ndarray) -> np.ndarray:
    """How many deadlines the clock skipped just before each row's cycle (0 for the first):
    after an overrun the loop skips the deadlines it missed and measures its lateness from
    the next one, so a wake-up after s skipped deadlines was late by s periods more."""
    skipped = np.zeros(len(k), dtype=np.int64)
    if len(k) > 1:
        skipped[1:] = np.maximum(np.diff(np.asarray(k, dtype=np.int64)) - 1, 0)
    return skipped


def lateness_with_skips_us(lateness_us: np.ndarray, k: np.ndarray, period_s: float) -> np.ndarray:
    """Each wake-up's lateness from the first deadline it missed (skip_before's periods added)."""
    return np.asarray(lateness_us, dtype=float) + skipped_before(k) * period_s * 1e6


# A wake-up this late is not the loop's own doing: the machine (a VM stall) or another
# process held it off its CPU. Which one the loop cannot tell: the emulator's Rerun threads,
# at FIFO priority, once did it (the test suite's FIFO-99 witnesses tell them apart).
EXTERNAL_STALL_US = 20_000.0


def stall_evidence(lateness_us: np.ndarray, k: np.ndarray | None = None, period_s: float = 0.001,
                   t0_unix_s: float | None = None) -> dict:
    """The loop's worst wake lateness, and whether it proves an external stall: a run whose
    link fault follows such a stall was stopped by something outside the loop, and says
    so. A wake-up that skipped cycles (the clock counts them missed and measures from the
    next deadline) was late by those cycles too: a loop held off its CPU for 100 ms once
    showed 0.02 ms. With the wall time of cycle 0's deadline, also when that wake-up came,
    to be matched with what else on the machine saw a stall then."""
    measured = np.asarray(lateness_us, dtype=float)
    late = measured if k is None else lateness_with_skips_us(measured, k, period_s)
    if not len(late):
        return {"max_wake_lateness_ms": 0.0, "external_stall": False}
    i = int(late.argmax())
    worst = float(late[i])
    evidence = {"max_wake_lateness_ms": round(worst / 1000, 2), "external_stall": worst > EXTERNAL_STALL_US}
    if t0_unix_s is not None and k is not None:
        evidence["max_wake_lateness_at_unix_s"] = round(t0_unix_s + float(k[i]) * period_s + measured[i] / 1e6, 3)
    return evidence


# A stall lies "before the fault" when it ends at most this long after its give-up window
# began: a fault is seen a cycle, or a RigStatus period (the firmware's SAFE), after its cause.
STALL_WINDOW_SLACK_S = 2 * RIG_STATUS.cycle_time_s


def give_up_s(cfg: HilConfig, kind: FaultKind, firmware_watchdog: bool) -> float | None:
    """How long a stall must last to cause a fault of this kind: the cycles or the time after
    which it is declared. None where no stall of the machine can: the loop's own overruns,
    a firmware SAFE that its watchdog did not cause (the overspeed trip), every other kind."""
    safety, period = cfg.safety, cfg.period_s
    if kind is FaultKind.REPLIES_LOST:
        return (safety.max_missed_replies + 1) * period
    if kind is FaultKind.REPLY_SHARE:
        return (REPLY_WINDOW_CYCLES - round(safety.min_reply_share * REPLY_WINDOW_CYCLES)) * period
    if kind is FaultKind.STATUS_LOST:
        return safety.status_timeout_s
    if kind is FaultKind.FIRMWARE_SAFE and firmware_watchdog:
        return WATCHDOG_TIMEOUT_S
    return None


def machine_stall(cfg: HilConfig, fault: dict | None, firmware_watchdog: bool, trace: dict | None,
                  t0_unix_s: float | None) -> dict | None:
    """For a run that ended in a fault (run.json's: kind, detail, cycle): whether a stall of
    the machine could have caused it, the window it must overlap (its give-up before the
    fault, on the wall clock, to be matched with what else saw a stall), and the loop's own
    longest hold-up overlapping it. None: no fault."""
    if fault is None:
        return None
    give_up = give_up_s(cfg, FaultKind(fault["kind"]), firmware_watchdog)
    if give_up is None or fault["cycle"] is None:
        return {"fault": fault["kind"], "a_stall_can_cause_it": False}
    period = cfg.period_s
    fault_s = fault["cycle"] * period
    start_s = fault_s - give_up - STALL_WINDOW_SLACK_S
    held_ms = 0.0
    if trace is not None and len(trace.get("k", [])):
        k = np.asarray(trace["k"], dtype=float)
        late_s = lateness_with_skips_us(trace["lateness_us"], trace["k"], period) * 1e-6
        woke_s = k * period + np.asarray(trace["lateness_us"], dtype=float) * 1e-6
        overlapping = (woke_s >= start_s) & (woke_s - late_s <= fault_s + period)
        held_ms = round(float(late_s[overlapping].max()) * 1000, 2) if overlapping.any() else 0.0
    window = None if t0_unix_s is None else [round(t0_unix_s + start_s, 3), round(t0_unix_s + fault_s + period, 3)]
    return {"fault": fault["kind"], "a_stall_can_cause_it": True, "give_up_ms": round(give_up * 1000, 1),
            "window_unix_s": window, "loop_held_up_ms": held_ms, "loop_held_up_long_enough": held_ms >= give_up * 1000}
