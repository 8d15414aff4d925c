"""The machine's transport floor (tests/transport_floor.py), which decides before the realtime
tests whether this machine can keep the contract's 1 kHz exchange at all: its figures are a
real exchange's, and its verdict follows from two of the contract's numbers."""

from transport_floor import FLOOR_P99_MAX_US, describe, measure

from firmware_protocol.contract import FIRMWARE_REPLY_BUDGET_US, PERIOD_S, REPLY_DEADLINE_S

from helpers import free_port


def test_the_floor_is_what_a_braking_cycle_leaves_the_exchange_and_within_the_reply_deadline():
    assert FLOOR_P99_MAX_US == PERIOD_S * 1e6 - (40 + 170 + 50) - FIRMWARE_REPLY_BUDGET_US - 40 == 500.0
    assert FLOOR_P99_MAX_US + FIRMWARE_REPLY_BUDGET_US <= REPLY_DEADLINE_S * 1e6


def test_a_second_of_the_floor_is_a_thousand_exchanges_each_answered_or_counted_missed():
    floor = measure(1.0, free_port())
    assert 950 <= floor["cycles"] <= 1001  # a 1 ms period for 1 s; derived, a loaded machine skips some
    assert 0 <= floor["missed"] < floor["cycles"]
    assert 0.0 < floor["rtt_p50_us"] <= floor["rtt_p99_us"]
    assert floor["below_floor"] == (floor["rtt_p99_us"] > 500.0)
    assert floor["missed"] == 0 or floor["rtt_p99_us"] > 0  # a miss is counted, and counts as late
    assert 0.0 < floor["master_cpu"] < 1.0 and 0.0 < floor["echo_cpu"] < 1.0


def test_a_machine_below_the_floor_is_told_why_no_realtime_run_can_keep_the_contract():
    figures = {"cycles": 10000, "missed": 46, "rtt_p50_us": 309.0, "rtt_p99_us": 779.0, "below_floor": True}
    said = describe(figures)
    assert "p50 309 us, p99 779 us, 46 replies after the 800 us deadline" in said
    assert said.endswith("over the 500 us that a braking cycle leaves the exchange (the period less the loop's 260 us "
                         "after the reply, the firmware's 200 us and 40 us of jitter), so no run here can keep the "
                         "contract whatever the product does")
    assert "contract" not in describe({**figures, "rtt_p99_us": 325.0, "below_floor": False})
