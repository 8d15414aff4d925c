"""The traces' headers are their row types' fields, each field holds its own value, and each
column's text (what the exports carry) says what the code puts in it."""

import math
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from abs_hil.config import HilConfig
from abs_hil.records.columns import HIL_DESCRIPTIONS, TRUTH_DESCRIPTIONS, unit
from abs_hil.records.rows import (
    CONTROL_FIELDS,
    ENUMS,
    HIL_COLUMNS,
    LATE_WAKE_US,
    NFFC_FIELDS,
    HilRow,
    SilRow,
    controller_fields,
)
from abs_hil.records.trace import read_csv
from abs_hil.runtime.dashboard import SERIES
from abs_hil.runtime.loop import trace_row
from abs_hil.safety.cycle import ControlCycle
from abs_hil.safety.supervisor import Phase
from firmware_protocol.bus import BusConfig
from firmware_protocol.truth import TRUTH_COLUMNS, TruthRow
from rig_sim.config import EmulatorConfig
from rig_sim.emulator import Emulator

from helpers import BIN, ROOT, free_port, hil_config, wait_held


def test_hil_row_fields_hold_the_cycle_values_they_are_named_for():
    cycle = ControlCycle(HilConfig())
    cycle.begin(7)
    cycle.compute()
    row = trace_row(cycle, 7, 0.000120, 0.000250, 15.5, 3, 2, True, 15, 1.25)
    assert isinstance(row, HilRow)
    assert (row.k, row.t_s, row.phase, row.fw_state) == (7, 0.007, Phase.RESTART, -1)
    assert row.request == cycle.command.request
    assert (row.reply, row.wheel_count, row.road_count) == (False, -1, -1)
    assert math.isclose(row.lateness_us, 120.0) and math.isclose(row.rtt_us, 250.0) and row.compute_us == 15.5
    assert (row.late_cycles, row.missed_cycles, row.late_frame, row.stop_signal, row.cpu_s) == (3, 2, True, 15, 1.25)
    assert (row.slip_ref, row.brake_duty) == (cycle.slip_ref, cycle.command.brake_duty)
    assert all(getattr(row, f) == 0.0 for f in CONTROL_FIELDS)  # not braking: no control terms
    centres, widths = cycle.controller.net.mf_params()
    assert [getattr(row, f"mf_c{i}") for i in range(1, 7)] == list(centres)
    assert [getattr(row, f"mf_sigma{i}") for i in range(1, 7)] == list(widths)


def test_while_braking_each_control_field_holds_the_controller_term_of_its_name():
    cycle = ControlCycle(HilConfig())
    ctl = cycle.controller
    for slip in (0.05, 0.12, 0.3):  # a few updates: every term and every consequent nonzero, and distinct
        ctl.update(0.1, slip, road_speed_mps=15.0)
    cycle.supervisor.phase = Phase.ABS
    row = trace_row(cycle, 7, 0.0, 0.0, 0.0, 0, 0, False, 0, 0.0)
    terms = {"e": ctl.error, "e_dot": ctl.error_rate, "tau_c": ctl.tau_c, "tau_n": ctl.tau_n, "tau": ctl.tau,
             "tau_brake": ctl.brake_torque_nm}
    assert set(terms) == set(CONTROL_FIELDS)
    assert len(set(terms.values())) == len(terms)  # a swap of two fields would show
    assert {name: getattr(row, name) for name in CONTROL_FIELDS} == terms
    weights = [getattr(row, f"f{i}{j}") for i in range(1, 4) for j in range(1, 4)]
    assert weights == list(ctl.net.f) and len(set(weights)) == 9


def test_controller_fields_while_braking_are_the_controllers_terms_then_the_nffc():
    cycle = ControlCycle(HilConfig())
    ctl = cycle.controller
    ctl.update(0.1, 0.05)
    fields = controller_fields(ctl, active=True)
    assert len(fields) == len(CONTROL_FIELDS) + len(NFFC_FIELDS)
    assert fields[:5] == (ctl.error, ctl.error_rate, ctl.tau_c, ctl.tau_n, ctl.tau)
    assert fields[-9:] == tuple(ctl.net.f)


def test_hil_and_sil_traces_share_the_controller_field_names_and_phase_spellings():
    shared = (*CONTROL_FIELDS, *NFFC_FIELDS, "slip_est", "slip_ref", "road_speed_mps", "brake_duty", "t_s", "phase")
    for name in shared:
        assert name in HilRow._fields and name in SilRow._fields
    assert {"ABS", "FULL_BRAKE"} <= set(ENUMS["phase"].values())


def test_every_dashboard_series_is_a_field_of_a_trace_row():
    fields = set(HilRow._fields) | set(SilRow._fields)
    assert {column for column, _ in SERIES.values()} <= fields


def test_emulator_truth_row_is_the_truth_csv_header(tmp_path):
    emulator = Emulator(EmulatorConfig(), out_dir=tmp_path)
    emulator._tick(0.001)
    emulator.cpu_s = emulator.wall_s = 0.0
    emulator._write_outputs()
    header, first = (tmp_path / "truth.csv").read_text().splitlines()[:2]
    assert tuple(header.split(",")) == TruthRow._fields
    values = dict(zip(TruthRow._fields, first.split(","), strict=False))
    assert (values["state"], values["road"], values["cycle"]) == ("IDLE", EmulatorConfig().rig.road, "-1")


# The name's suffix is the project's unit rule (road_speed_mps); longest suffix first.
SUFFIX_UNITS = (("_radps", "rad/s"), ("_mps", "m/s"), ("_nm", "N m"), ("_us", "us"), ("_m", "m"), ("_s", "s"))


def test_each_column_has_one_text_and_a_unit_its_name_agrees_with():
    for columns, fields in ((HIL_COLUMNS, HilRow._fields), (TRUTH_COLUMNS, TruthRow._fields)):
        assert tuple(columns) == fields
        for name, column in columns.items():
            suffix = next((u for s, u in SUFFIX_UNITS if name.endswith(s)), None)
            assert suffix is None or column.unit == suffix, name
            assert column.text and unit(name) in (HIL_COLUMNS.get(name, column).unit, column.unit)
    assert HIL_DESCRIPTIONS["late_cycles"] == HIL_COLUMNS["late_cycles"].text  # the exports' text is the table's
    assert TRUTH_DESCRIPTIONS["cpu_s"] == TRUTH_COLUMNS["cpu_s"].text


@pytest.mark.realtime
def test_the_counters_count_what_their_texts_say_late_wake_ups_and_skipped_deadlines(tmp_path):
    """late_cycles: wake-ups more than LATE_WAKE_US late; missed_cycles: deadlines the clock
    skipped. A realtime run whose loop is stopped (SIGSTOP) for 30 ms mid-run has both."""
    assert f"more than {LATE_WAKE_US:g} us late" in HIL_COLUMNS["late_cycles"].text
    assert "skipped" in HIL_COLUMNS["missed_cycles"].text
    out, port = tmp_path / "run", free_port()
    proc = subprocess.Popen([str(BIN / "abs-hil"), "run", "--config", str(hil_config(tmp_path, port)), "--quiet",
                             "--rerun", "off", "--out", str(out), "--set", "experiment.max_duration_s=4"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # The emulator up, the loop starts: a fixed wait from the launch stopped it still starting
    # up (no deadline yet) in a suite run on the AMD VM.
    wait_held(BusConfig(port=port), "rig", proc)
    time.sleep(1.0)
    os.kill(proc.pid, signal.SIGSTOP)
    time.sleep(0.03)
    os.kill(proc.pid, signal.SIGCONT)
    proc.communicate(timeout=60)
    trace = read_csv(out / "trace.csv")
    k, lateness = trace["k"].astype(int), trace["lateness_us"]
    late, missed = trace["late_cycles"].astype(int), trace["missed_cycles"].astype(int)
    assert np.array_equal(late, np.cumsum(lateness > LATE_WAKE_US))
    skipped = np.diff(k) - 1  # the cycles with no row: deadlines the clock skipped
    assert np.array_equal(np.diff(missed), skipped)
    assert skipped.max() >= 20 and late[-1] >= 1  # the 30 ms stop shows in both (a 1 ms period)
