"""The supervisor's link rules, cycle by cycle."""

from abs_hil.safety.supervisor import REPLY_WINDOW_CYCLES, FaultKind, Limits, Phase, Supervisor
from firmware_protocol.frames import FirmwareState

LIMITS = Limits(min_speed_mps=3.0, overspeed_mps=23.6, max_missed_replies=40, max_overruns=25,
                status_timeout_cycles=100, min_replies_per_window=round(0.2 * REPLY_WINDOW_CYCLES))


def run(pattern, cycles=2000):
    """Feed replies by `pattern(k)` (True: a usable reply) to a connected supervisor."""
    sup = Supervisor(LIMITS)
    for k in range(cycles):
        ok = k < 5 or pattern(k)
        sup.note_reply(ok)
        sup.step(k, 10.0, FirmwareState.SPIN_UP if k else FirmwareState.IDLE, k % 10 == 0, True)
        if sup.phase is Phase.FAULT:
            return sup, k
    return sup, None


def test_a_steady_loss_that_never_misses_40_in_a_row_still_ends_the_run():
    sup, k = run(lambda k: k % 6 == 0)  # one reply in six: 17 %, never 40 missed in a row
    assert k is not None and k < 2 * REPLY_WINDOW_CYCLES
    assert sup.fault.kind is FaultKind.REPLY_SHARE
    assert f"of the last {REPLY_WINDOW_CYCLES} cycles" in sup.fault.detail


def test_one_reply_in_four_is_enough_to_go_on():
    sup, k = run(lambda k: k % 4 == 0)
    assert k is None, sup.fault


def test_forty_missed_in_a_row_end_the_run_on_the_41st():
    sup, k = run(lambda k: not 1000 <= k < 1100)
    assert sup.fault.kind is FaultKind.REPLIES_LOST and k == 1040
    assert "41 cycles in a row" in sup.fault.detail


def test_abs_starts_when_the_estimate_reaches_the_spin_up_threshold_not_at_the_next_status():
    import dataclasses
    sup = Supervisor(dataclasses.replace(LIMITS, spin_up_mps=19.444))
    sup.note_reply(True)
    sup.step(0, 0.0, FirmwareState.IDLE, True, True)
    for k, speed in enumerate((19.40, 19.43, 19.445), start=1):
        sup.note_reply(True)
        sup.step(k, speed, FirmwareState.SPIN_UP, False, True)  # the firmware's status still says SPIN_UP
    assert sup.phase is Phase.ABS and sup.brake_start_cycle == 3



def test_a_wake_up_that_skipped_cycles_counts_them_as_lateness_in_the_stall_evidence():
    import numpy as np

    from abs_hil.analysis.stalls import stall_evidence
    k = np.array([0, 1, 2, 103, 104])            # the loop skipped 100 cycles
    lateness = np.array([10.0, 20.0, 30.0, 24.0, 15.0])
    evidence = stall_evidence(lateness, k, 0.001)
    assert evidence["max_wake_lateness_ms"] == 100.02 and evidence["external_stall"]
    assert not stall_evidence(lateness, np.arange(5), 0.001)["external_stall"]
    # When it woke, on the wall clock: cycle 103's deadline and its own 24 us.
    assert stall_evidence(lateness, k, 0.001, t0_unix_s=1000.0)["max_wake_lateness_at_unix_s"] == 1000.103


def test_a_stall_is_looked_for_only_inside_the_give_up_window_before_the_fault_and_never_for_an_overrun():
    import numpy as np

    from abs_hil.analysis.stalls import give_up_s, machine_stall
    from abs_hil.config import HilConfig
    cfg = HilConfig()
    assert give_up_s(cfg, FaultKind.REPLIES_LOST, False) == 0.041            # 40 missed + the 41st
    assert give_up_s(cfg, FaultKind.REPLY_SHARE, False) == 0.4                 # 400 of 500 without a reply
    assert give_up_s(cfg, FaultKind.STATUS_LOST, False) == cfg.safety.status_timeout_s
    assert give_up_s(cfg, FaultKind.FIRMWARE_SAFE, True) == 0.05               # the watchdog
    assert give_up_s(cfg, FaultKind.FIRMWARE_SAFE, False) is None              # the overspeed trip: not a stall
    assert give_up_s(cfg, FaultKind.OVERRUN, False) is None                    # the loop's own slowness
    fault = {"kind": FaultKind.FIRMWARE_SAFE.value, "detail": "SAFE", "cycle": 5000}  # as run.json has it
    k = np.array([*range(0, 4000), *range(4060, 5001)])     # held off 60 ms from cycle 4000: long before the fault
    trace = {"k": k, "lateness_us": np.full(len(k), 20.0)}
    early = machine_stall(cfg, fault, True, trace, 1000.0)
    assert early["a_stall_can_cause_it"] and early["loop_held_up_ms"] < 1 and not early["loop_held_up_long_enough"]
    k = np.array([*range(0, 4930), *range(4990, 5001)])     # held off 60 ms just before it
    near = machine_stall(cfg, fault, True, {"k": k, "lateness_us": np.full(len(k), 20.0)}, 1000.0)
    assert near["loop_held_up_long_enough"] and near["loop_held_up_ms"] == 60.02
    assert near["window_unix_s"] == [1004.93, 1005.001]  # 50 ms and two status periods before the fault
    overrun = {**fault, "kind": FaultKind.OVERRUN.value}
    assert machine_stall(cfg, overrun, False, trace, 1000.0) == {"fault": "overrun", "a_stall_can_cause_it": False}
    assert machine_stall(cfg, {**fault, "kind": FaultKind.FIRMWARE_SAFE.value}, False, trace, 1000.0) == \
        {"fault": "firmware_safe", "a_stall_can_cause_it": False}  # SAFE by the overspeed trip: no stall does that
