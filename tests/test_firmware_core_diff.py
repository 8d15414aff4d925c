"""The C firmware core (firmware/core/abs_rig_fw.c) against its Python twin
(rig_sim/firmware_core.py): the same hypothesis-made streams, whole braking runs among
them, with lost, late, duplicated, corrupted and replayed commands, RESET mid-brake, duties
above the clamp, Requests 6-15, wrong lengths and CRCs, overspeed, silence and counters and
clocks that wrap. Every frame, output and state is equal after every call; a failing stream
is shrunk and printed."""

from collections import Counter

from hypothesis import HealthCheck, example, given, settings

from firmware_protocol.frames import FirmwareState
from rig_sim.firmware_c import CFirmwareCore, load
from rig_sim.firmware_core import STATE_FIELDS, FirmwareCore

from firmware_streams import covering_stream, drive, streams

STREAMS = 500
F = {name: i for i, name in enumerate(STATE_FIELDS)}


def test_the_c_core_and_the_python_core_answer_every_stream_alike():
    lib = load()
    seen: Counter[str] = Counter()

    @settings(max_examples=STREAMS, deadline=None, print_blob=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(streams())
    @example(covering_stream())  # every rule reached whatever is drawn: the coverage check below holds by it
    def one(stream):
        py, c = FirmwareCore(stream.limits), CFirmwareCore(stream.limits, lib)
        seen["streams"] += 1
        for n, ((ev, out_py, st_py), (_, out_c, st_c)) in enumerate(zip(drive(py, stream), drive(c, stream),
                                                                         strict=True)):
            assert out_py == out_c, f"event {n} {ev}: Python {out_py}, C {out_c}"
            if st_py != st_c:
                diff = {f: (a, b) for f, a, b in zip(STATE_FIELDS, st_py, st_c, strict=True) if a != b}
                raise AssertionError(f"event {n} {ev}: state differs (Python, C): {diff}")
            seen[FirmwareState(st_py[F["state"]]).name] += 1
            seen["overspeed trip"] += st_py[F["fault_overspeed"]]
            seen["watchdog"] += st_py[F["fault_watchdog"]]
            seen["clamped"] += st_py[F["cmd_brake_raw"]] > stream.limits.brake_clamp_pwm == st_py[F["brake_pwm"]]
            seen["clock wrapped"] += ev[0] == "tick" and ev[1] < 1000
        final = dict(zip(STATE_FIELDS, st_py, strict=True))
        for rule in ("rx_stale", "rx_undefined_value", "rx_wrong_length", "rx_wrong_crc", "rx_ok_some_lost",
                     "rx_repeated", "other_frames"):
            seen[rule] += final[rule] > 0

    one()
    # The streams reach every rule both cores have: a differential test of streams that never
    # trip, stop or refuse would prove nothing about those rules.
    missing = [rule for rule in ("STOPPED", "SAFE", "FULL_BRAKE", "BRAKING", "overspeed trip", "watchdog", "clamped",
                                 "clock wrapped", "rx_stale", "rx_undefined_value", "rx_wrong_length", "rx_wrong_crc",
                                 "rx_ok_some_lost", "rx_repeated", "other_frames") if not seen[rule]]
    assert seen["streams"] >= STREAMS and not missing, (missing, seen)
    print(f"{seen['streams']} streams: " + ", ".join(f"{k} {v}" for k, v in sorted(seen.items())))
