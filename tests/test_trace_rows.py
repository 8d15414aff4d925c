"""The traces' headers are their row types' fields, and each field holds its own value."""

import math

from abs_hil.config import HilConfig
from abs_hil.records.rows import CONTROL_FIELDS, ENUMS, NFFC_FIELDS, HilRow, SilRow, controller_fields
from abs_hil.runtime.dashboard import SERIES
from abs_hil.runtime.loop import trace_row
from abs_hil.safety.cycle import ControlCycle
from abs_hil.safety.supervisor import Phase
from firmware_protocol.truth import TruthRow
from rig_sim.config import EmulatorConfig
from rig_sim.emulator import Emulator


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
