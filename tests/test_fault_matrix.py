"""Link faults injected by the real emulator against the real realtime loop: frame loss,
late replies, a firmware stall, duplicated and corrupted frames. Each test records its
figures for docs/fault-matrix.md (make fault-table)."""

import json

import can
import pytest

from abs_hil.safety.supervisor import FaultKind
from firmware_protocol.codec import BRAKE_COMMAND, RIG_STATUS, RIG_THRESHOLDS, RIG_TIMING, WHEEL_ENCODERS
from firmware_protocol.frames import Request
from rig_sim.config import FIRMWARE_DEFAULT

from helpers import (
    FIRMWARE_NAME,
    free_port,
    hil_config,
    realtime_run,
    record_fault,
    rig_ended_safe,
    run_cli,
    yaml_config,
)

pytestmark = pytest.mark.realtime
# How the controller gives up on a link that loses too much.
GIVE_UP = {k.value for k in (FaultKind.REPLIES_LOST, FaultKind.REPLY_SHARE, FaultKind.STATUS_LOST)}

# The rig's frames, by the name summary.json counts them under.
STREAMS = {"wheel_encoders": WHEEL_ENCODERS, "rig_status": RIG_STATUS, "rig_timing": RIG_TIMING,
           "rig_thresholds": RIG_THRESHOLDS}
BY_ID = {codec.frame_id: codec for codec in STREAMS.values()}


def run_with_faults(tmp_path, faults: dict, expect_fault: bool = False, firmware: str = FIRMWARE_DEFAULT):
    """One realtime run with the emulator injecting `faults`. A run ended by a proven external
    stall is counted and run again (conftest), unless the run may end in a fault and the
    controller gave up itself: the firmware's watchdog then tripped first only if it stalled."""
    attempt = iter(range(2))

    def start():
        run_dir = tmp_path / f"attempt{next(attempt)}"
        port = free_port()
        emu = yaml_config(run_dir, "configs/emulator.yaml", "emulator.yaml", bus__port=port, faults=faults,
                          firmware=firmware)
        cfg = hil_config(run_dir, port, emulator__config=str(emu))
        out = run_dir / "run"
        result = run_cli("abs-hil", "run", "--config", str(cfg), "--quiet", "--rerun", "off", "--out", str(out),
                         timeout=120)
        summary = json.loads((out / "summary.json").read_text())
        injected = json.loads((out / "emulator.json").read_text())["faults_injected"]
        return result, summary, injected, out

    def not_given_up(summary):
        return not (expect_fault and (summary.get("fault") or {}).get("kind") in GIVE_UP)

    return realtime_run(f"faults {faults}", start, rerun_if=not_given_up)


def worst_slip_rms(s) -> float:
    """nan when the run ended before braking (no segments): every bound on it then fails."""
    return max((seg["slip_rms_error"] for seg in s.get("segments", [])), default=float("nan"))


def total(s, status: str) -> int:
    return sum(s["frames"][stream][status] for stream in STREAMS)


def received_frames(run_dir):
    """Every frame the controller read, from its can.log: (id, payload)."""
    return [(m.arbitration_id, bytes(m.data)) for m in can.CanutilsLogReader(str(run_dir / "can.log")) if m.is_rx]


def sent_frames(run_dir):
    """Every frame the controller sent, from its can.log: (id, payload)."""
    return [(m.arbitration_id, bytes(m.data)) for m in can.CanutilsLogReader(str(run_dir / "can.log")) if not m.is_rx]


def longest_gap(trace_csv, within_k: tuple[int, int]) -> tuple[int, str]:
    """Longest run of cycles without a usable reply that overlaps the cycles `within_k`,
    and the phase it started in. Counted by cycle number: cycles the loop skipped after an
    overrun are part of the gap."""
    import csv
    best, phase, last_k, last_phase = 0, "", None, ""
    for row in csv.DictReader(open(trace_csv)):
        if row["reply"] != "0":
            k = int(row["k"])
            if last_k is not None and last_k < within_k[1] and k > within_k[0] and k - last_k - 1 > best:
                best, phase = k - last_k - 1, last_phase
            last_k, last_phase = k, row["phase"]
    return best, phase


@pytest.mark.parametrize("direction", ["drop_rx", "drop_tx"])
@pytest.mark.parametrize("rate", [0.01, 0.05, 0.20])
def test_braking_goes_on_through_frame_loss(tmp_path, direction, rate):
    result, s, injected, _ = run_with_faults(tmp_path, {"seed": 1, direction: rate})
    # slip RMS bound: 3 x the worst of these six rows over 5 runs each, 0.0056 (drop_rx 20 %),
    # 2026-12-17, the 2-core Intel Xeon VM: 0.0168, taken as 0.015.
    missed = s["frames"]["wheel_encoders"]["NO_NEW_DATA"]
    where = "commands lost on the way to the rig" if direction == "drop_rx" else "the rig's frames lost"
    record_fault("loss", f"{direction} {rate:.0%} ({where})", "braking goes on; STOPPED",
                 f"{s['result'].split(';')[0]}; {missed} of {s['cycles']} replies missing; "
                 f"slip RMS {worst_slip_rms(s):.4f}; {s['missed_cycles']} loop overruns",
                 order=(direction == "drop_tx") + rate, injected=injected[direction], missed=missed)
    assert result.returncode == 0, s["result"]
    assert missed >= 0.5 * rate * s["cycles"]   # the loss happened and was counted
    assert worst_slip_rms(s) < 0.015


def test_the_controller_gives_up_on_a_link_that_loses_nearly_everything(tmp_path):
    result, s, _, out = run_with_faults(tmp_path, {"seed": 1, "drop_tx": 0.9}, expect_fault=True)
    assert result.returncode == 1
    assert s["fault"]["kind"] in GIVE_UP, s["result"]  # replies or status, whichever first
    assert s["cycles"] < 5000  # it gives up long before the spin-up could finish
    commands = [BRAKE_COMMAND.decode(data) for fid, data in sent_frames(out) if fid == BRAKE_COMMAND.frame_id]
    assert all(c.request is Request.RELEASE and c.brake_duty == 0 for c in commands[-5:])
    ended = rig_ended_safe(out)  # the safe command as the rig received it, from the emulator's record
    record_fault("loss", "drop_tx 90%", "the controller gives up: FAULT, safe command, exit 1",
                 f"FAULT after {s['cycles']} cycles ({s['cycles']} ms), 5 RELEASE sent; {ended}", order=1.9)


@pytest.mark.parametrize("direction, rate", [("drop_tx", 0.35), ("drop_tx", 0.5), ("drop_rx", 0.5),
                                             ("drop_rx", 0.8)])
def test_heavy_loss_either_brakes_through_or_gives_up_safely(tmp_path, direction, rate):
    """Where the controller gives up: 40 replies in a row, fewer than 20 % of 500 cycles, or
    100 ms of RigStatus, missing."""
    result, s, _, out = run_with_faults(tmp_path, {"seed": 1, direction: rate}, expect_fault=True)
    assert result.returncode in (0, 1), result.stderr
    if result.returncode:
        assert s["fault"]["kind"] in GIVE_UP, s["result"]
        commands = [BRAKE_COMMAND.decode(data) for fid, data in sent_frames(out)]
        assert all(c.request is Request.RELEASE and c.brake_duty == 0 for c in commands[-5:])
        measured = (f"{s['result'].split(';')[0].split(' (')[0]} after {s['cycles']} cycles; 5 RELEASE sent; "
                    f"{rig_ended_safe(out)}")
    else:
        assert worst_slip_rms(s) < 0.033  # 3 x the worst of 5 runs each at drop_tx 35 %, 50 %, drop_rx 50 %: 0.0111
        measured = f"STOPPED; {s['frames']['wheel_encoders']['NO_NEW_DATA']} of {s['cycles']} replies missing; " \
                   f"slip RMS {worst_slip_rms(s):.4f}"
    record_fault("loss", f"{direction} {rate:.0%}", "brakes through, or gives up: FAULT, safe command, exit 1",
                 measured, order=(direction == "drop_tx") + rate)


def test_late_replies_are_never_used_and_braking_goes_on(tmp_path):
    result, s, injected, _ = run_with_faults(tmp_path, {"seed": 2, "delay_fraction": 0.05, "delay_s": 0.002})
    stale = s["frames"]["wheel_encoders"]["STALE"] + s["frames"]["late_frames"]
    missed = s["frames"]["wheel_encoders"]["NO_NEW_DATA"]
    record_fault("delay", "5% of replies 2 ms late (deadline 0.8 ms)", "late replies counted, never used; STOPPED",
                 f"{s['result'].split(';')[0]}; {injected['delay']} delayed, {stale} stale or late replies "
                 f"discarded, {missed} cycles without a reply; slip RMS {worst_slip_rms(s):.4f}",
                 injected=injected["delay"], stale=stale)
    assert result.returncode == 0, s["result"]
    assert injected["delay"] > 100
    # Each delayed reply is missing in its cycle and discarded when it comes. The status frames
    # are delayed too: replies are this share of what the firmware sends (the DBC's cycle times).
    reply_share = (1 / WHEEL_ENCODERS.cycle_time_s) / sum(
        1 / codec.cycle_time_s for codec in (WHEEL_ENCODERS, RIG_STATUS, RIG_TIMING, RIG_THRESHOLDS))
    assert missed >= stale >= 0.9 * reply_share * injected["delay"]
    assert worst_slip_rms(s) < 0.0066  # 3 x the worst of 5 runs, 0.0022 (2026-12-17)


def test_every_reply_delayed_within_the_deadline_is_still_used(tmp_path):
    result, s, injected, _ = run_with_faults(tmp_path, {"seed": 2, "delay_fraction": 1.0, "delay_s": 0.0003})
    assert "timing_us" in s, s["result"]  # the run got as far as its loop
    rtt = s["timing_us"]["round_trip"]
    used = s["frames"]["wheel_encoders"]["OK"] + s["frames"]["wheel_encoders"]["OK_SOME_LOST"]
    record_fault("delay", "every frame of the rig 0.3 ms late", "used while within the 0.8 ms deadline; STOPPED",
                 f"{s['result'].split(';')[0]}; {used} of {s['cycles']} replies used, round trip p50 "
                 f"{rtt['p50']:.0f} us, p99 {rtt['p99']:.0f} us; slip RMS {worst_slip_rms(s):.4f}", used=used)
    assert result.returncode == 0, s["result"]
    assert rtt["p50"] >= 300  # the delay happened ...
    assert used >= 0.5 * s["cycles"]  # ... and the replies within the deadline were taken
    assert worst_slip_rms(s) < 0.0039  # 3 x the worst of 5 runs, 0.0013 (2026-12-17)


@pytest.mark.parametrize("firmware", ["c", "python"])
def test_a_30_ms_firmware_stall_mid_brake_is_ridden_out(tmp_path, firmware):
    result, s, injected, out = run_with_faults(tmp_path, {"seed": 0, "timeline": [
        {"at_s": 5.3, "kind": "stall", "for_s": 0.030}]}, firmware=firmware)
    # The gap of the stall (the firmware's 5.3 s is the controller's cycle 5300 within a few
    # cycles), not the run's longest: a machine stall in the spin-up once left a longer one.
    gap, phase = longest_gap(out / "trace.csv", within_k=(5250, 5400))
    record_fault("stall", f"firmware stalled 30 ms mid-brake, {FIRMWARE_NAME[firmware]}",
                 "ridden out (give-up is 40 cycles); STOPPED",
                 f"{s['result'].split(';')[0]}; longest gap {gap} cycles, in {phase}; "
                 f"slip RMS {worst_slip_rms(s):.4f}", gap=gap)
    assert result.returncode == 0, s["result"]
    assert 29 <= gap <= 40 and phase in ("ABS", "FULL_BRAKE"), (gap, phase)
    assert worst_slip_rms(s) < 0.0048  # 3 x the worst of 5 runs, 0.0016 (2026-12-17)


def test_duplicated_frames_are_rejected_and_counted(tmp_path):
    result, s, injected, out = run_with_faults(tmp_path, {"seed": 3, "duplicate": 0.05})
    frames = received_frames(out)
    repeats = [b for a, b in zip(frames, frames[1:], strict=False) if a == b]  # a genuine frame never repeats at once
    duplicates = len(repeats)
    genuine = {name: sum(i == c.frame_id for i, _ in frames) - sum(i == c.frame_id for i, _ in repeats)
               for name, c in STREAMS.items()}
    accepted = {name: s["frames"][name]["OK"] + s["frames"][name]["OK_SOME_LOST"] for name in STREAMS}
    # A duplicated reply arrives after its cycle's reply was taken: STALE (or read late); so
    # is a duplicated 10 ms or 100 ms frame, whose time or sequence has not moved forward.
    fw = s["frames"]
    record_fault("duplicate", "5% of the rig's frames sent twice", "every duplicate rejected and counted, none used; "
                 "STOPPED", f"{s['result'].split(';')[0]}; {injected['duplicate']} duplicated, {duplicates} reached "
                 f"the controller; rejected: {total(s, 'REPEATED')} REPEATED, {total(s, 'STALE')} stale "
                 f"({fw['wheel_encoders']['STALE']} of them replies), {fw['late_frames']} read late; "
                 "no frame accepted twice", injected=injected["duplicate"],
                 duplicates=duplicates)
    assert result.returncode == 0, s["result"]
    assert injected["duplicate"] > 400
    assert injected["duplicate"] - 3 <= duplicates <= injected["duplicate"]  # the last few may be in flight
    assert total(s, "REPEATED") + total(s, "STALE") + fw["late_frames"] >= duplicates
    for name in STREAMS:
        assert accepted[name] <= genuine[name], name  # none used twice


def test_corrupted_frames_are_rejected_and_counted(tmp_path):
    result, s, injected, out = run_with_faults(tmp_path, {"seed": 4, "corrupt": 0.05})
    bad_crc = sum(1 for fid, data in received_frames(out) if not BY_ID[fid].crc_ok(data))
    wrong_crc, late = total(s, "WRONG_CRC"), s["frames"]["late_frames"]
    record_fault("corrupt", "5% of the rig's frames with one bit flipped", "every one rejected (CRC) and counted; "
                 "STOPPED", f"{s['result'].split(';')[0]}; {injected['corrupt']} corrupted, {bad_crc} reached the "
                 f"controller, {wrong_crc} rejected as WRONG_CRC, the rest read after a deadline (never used); "
                 f"slip RMS {worst_slip_rms(s):.4f}", injected=injected["corrupt"], wrong_crc=wrong_crc)
    assert result.returncode == 0, s["result"]
    assert injected["corrupt"] > 400
    assert injected["corrupt"] - 3 <= bad_crc <= injected["corrupt"]
    # CRC-8 catches every single-bit error; only frames read after a deadline skip the check.
    assert bad_crc - late <= wrong_crc <= bad_crc
    assert worst_slip_rms(s) < 0.0108  # 3 x the worst of 5 runs, 0.0036 (2026-12-17)
