"""`abs-hil export`: a run folder read back by the library other people would use
(asammdf with the DBC, scipy.io.loadmat, python-can's LogReader, pyarrow) holds every
value of the folder, within what each format stores; a folder that is not whole is
refused in one line, with nothing written."""

import json
import shutil

import can
import cantools
import numpy as np
import pytest
import yaml

from abs_hil.export.mat import MatTooLarge, check_fits_v5, matlab_name
from abs_hil.records.rows import ENUMS
from abs_hil.records.trace import read_csv
from firmware_protocol.codec import DBC_PATH

from helpers import hil_config, run_cli


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """One lockstep run of the default experiment (a HIL run against the emulator)."""
    tmp = tmp_path_factory.mktemp("export")
    out = tmp / "run"
    result = run_cli("abs-hil", "run", "--config", str(hil_config(tmp)), "--clock", "lockstep", "--quiet",
                     "--rerun", "off", "--out", str(out))
    assert result.returncode == 0, result.stderr
    return out


@pytest.fixture
def folder(run_dir, tmp_path):
    """A copy of the run's folder that a test may change."""
    return shutil.copytree(run_dir, tmp_path / "run")


def export(folder, fmt, *args):
    return run_cli("abs-hil", "export", str(folder), "--to", fmt, *args)


def frames_of(folder):
    return list(can.CanutilsLogReader(str(folder / "can.log")))


def test_mf4_holds_the_frames_as_bus_logging_that_asammdf_decodes_with_the_attached_dbc(folder):
    from asammdf import MDF
    result = export(folder, "mf4")
    assert result.returncode == 0, result.stderr
    mdf = MDF(str(folder / "run.mf4"))
    sent = frames_of(folder)
    raw = mdf.get("CAN_DataFrame")
    start = mdf.header.start_time.timestamp()
    assert len(raw.samples) == len(sent) > 10000
    assert np.array_equal(raw.samples["CAN_DataFrame.ID"], [m.arbitration_id for m in sent])
    assert np.array_equal(raw.samples["CAN_DataFrame.Dir"], [0 if m.is_rx else 1 for m in sent])
    assert all(bytes(row[:m.dlc]) == bytes(m.data)
               for row, m in zip(raw.samples["CAN_DataFrame.DataBytes"], sent, strict=True))
    # float64 seconds from the header's start: within a microsecond of candump's stamps
    assert np.max(np.abs(start + raw.timestamps - [m.timestamp for m in sent])) < 1e-6
    # The DBC travels in the file, and asammdf decodes the frames through it.
    attached, name, _ = mdf.extract_attachment(0)
    assert attached == DBC_PATH.read_bytes()
    decoded = mdf.extract_bus_logging(database_files={"CAN": [(DBC_PATH, 0)]})
    db = cantools.database.load_file(str(DBC_PATH))
    checked = 0
    for i, group in enumerate(decoded.groups):  # a group per message, every signal a channel
        message = db.get_message_by_name(group.channel_group.comment.split(" message ")[1].split()[0])
        frames = [db.decode_message(m.arbitration_id, bytes(m.data), decode_choices=False)
                  for m in sent if m.arbitration_id == message.frame_id]
        for channel in group.channels[1:]:
            got = decoded.get(channel.name, group=i, raw=channel.conversion is not None
                              and "text_0" in str(channel.conversion)).samples
            np.testing.assert_allclose(got.astype(float), [f[channel.name] for f in frames], rtol=1e-12,
                                       err_msg=f"{message.name}.{channel.name}")
            checked += 1
    assert checked == sum(len(m.signals) for m in db.messages)  # every signal of every message


def test_mf4_holds_both_traces_with_units_and_the_enums_as_text(folder):
    from asammdf import MDF
    assert export(folder, "mf4").returncode == 0
    mdf = MDF(str(folder / "run.mf4"))
    trace, truth = read_csv(folder / "trace.csv"), read_csv(folder / "truth.csv")
    for name, values in trace.items():
        channel = mdf.get(name, group=1)
        if name in ENUMS:
            assert [t.decode() for t in channel.samples] == values.tolist(), name
        else:
            assert np.array_equal(channel.samples, values, equal_nan=True), name  # float64, exactly
    assert mdf.get("road_speed_mps", group=1).unit == "m/s" and mdf.get("tau", group=1).unit == "N m"
    assert "estimator" in mdf.get("road_speed_mps", group=1).comment
    for name, values in truth.items():  # every column of the emulator's truth
        channel = mdf.get(name, group=2)
        if values.dtype.kind == "U":
            assert [t.decode() for t in channel.samples] == values.tolist(), name
        else:
            assert np.array_equal(channel.samples, values, equal_nan=True), name


def test_mat_loads_in_scipy_as_matlab_would_with_every_column_config_and_summary(folder):
    import scipy.io
    assert export(folder, "mat").returncode == 0
    mat = scipy.io.loadmat(str(folder / "run.mat"), simplify_cells=True)
    trace = read_csv(folder / "trace.csv")
    names = dict(map(tuple, mat["trace"]["column_names"]))
    assert set(names) == set(trace)
    for column, values in trace.items():
        got = mat["trace"][names[column]]
        if values.dtype.kind == "U":
            assert [s.rstrip() for s in got] == values.tolist(), column  # a char matrix, blank-padded
        else:
            assert np.array_equal(got, values, equal_nan=True), column
    assert mat["trace_units"]["slip_ref"] == "1" and mat["truth_units"]["road_distance_m"] == "m"
    truth = read_csv(folder / "truth.csv")
    assert np.array_equal(mat["truth"]["wheel_omega_radps"], truth["wheel_omega_radps"])
    config = yaml.safe_load((folder / "config.yaml").read_text())
    assert mat["config"]["experiment"]["slip_ref"] == config["experiment"]["slip_ref"]
    assert config["emulator"]["config"] is None and np.size(mat["config"]["emulator"]["config"]) == 0  # null: []
    summary = json.loads((folder / "summary.json").read_text())
    assert mat["summary"]["result"] == summary["result"] and mat["summary"]["cycles"] == summary["cycles"]
    sent = frames_of(folder)
    assert mat["frames"]["data"].shape == (len(sent), 8)
    assert np.array_equal(mat["frames"]["id"], [m.arbitration_id for m in sent])
    assert np.array_equal(mat["frames"]["t_unix_s"], [m.timestamp for m in sent])


def test_names_become_valid_matlab_identifiers_without_clashes():
    taken = set()
    assert [matlab_name(n, taken) for n in ("p99.9", "p99_9", "1st", "", "a" * 70)] == \
        ["p99_9", "p99_9_2", "x1st", "x", "a" * 63]


def test_a_variable_too_large_for_mat_v5_is_refused_naming_mf4_and_parquet():
    with pytest.raises(MatTooLarge, match="--to mf4 or --to parquet"):
        check_fits_v5({"trace": {"t_s": np.zeros(200)}}, limit=1000)  # 1600 bytes over a 1000-byte limit
    check_fits_v5({"trace": {"t_s": np.zeros(100)}}, limit=1000)


@pytest.mark.parametrize("fmt", ["blf", "asc"])
def test_blf_and_asc_read_back_through_python_cans_log_reader(folder, fmt):
    assert export(folder, fmt).returncode == 0
    sent, back = frames_of(folder), list(can.LogReader(str(folder / f"run.{fmt}")))
    assert len(back) == len(sent)
    for a, b in zip(sent, back, strict=True):
        assert (a.arbitration_id, bytes(a.data), a.dlc, a.is_rx) == (b.arbitration_id, bytes(b.data), b.dlc, b.is_rx)
    t_sent = np.array([m.timestamp for m in sent])
    t_back = np.array([m.timestamp for m in back])
    if fmt == "asc":  # relative to the first frame, to the microsecond
        assert np.max(np.abs((t_back - t_back[0]) - (t_sent - t_sent[0]))) <= 1.5e-6
    else:
        assert np.max(np.abs(t_back - t_sent)) < 1e-6


def test_parquet_tables_hold_every_value_with_units_and_the_config(folder):
    import pyarrow.parquet as pq
    assert export(folder, "parquet").returncode == 0
    table = pq.read_table(folder / "run.parquet" / "trace.parquet")
    trace = read_csv(folder / "trace.csv")
    assert table.column_names == list(trace)
    for column, values in trace.items():
        got = table.column(column).to_pylist()
        assert got == values.tolist() if values.dtype.kind == "U" else np.array_equal(got, values, equal_nan=True)
    assert table.schema.field("road_speed_mps").metadata[b"unit"] == b"m/s"
    assert table.schema.metadata[b"config_yaml"].decode() == (folder / "config.yaml").read_text()
    frames = pq.read_table(folder / "run.parquet" / "frames.parquet")
    assert frames.num_rows == len(frames_of(folder))
    truth = pq.read_table(folder / "run.parquet" / "truth.parquet")
    assert truth.num_rows == len(read_csv(folder / "truth.csv")["t_s"])


def test_a_real_rigs_folder_has_no_truth_and_exports_without_it(folder):
    from asammdf import MDF
    config = yaml.safe_load((folder / "config.yaml").read_text())
    config["emulator"]["start"] = False
    (folder / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    (folder / "truth.csv").unlink()
    assert export(folder, "mf4").returncode == 0
    groups = [g.channel_group.comment.split(":")[0] for g in MDF(str(folder / "run.mf4")).groups]
    assert "trace.csv" in groups and "truth.csv" not in groups


def leftovers(folder, before):
    return sorted(p.name for p in folder.iterdir() if p.name not in before)


@pytest.mark.parametrize("name", ["summary.json", "config.yaml", "trace.csv", "can.log", "truth.csv"])
def test_a_folder_missing_a_file_its_kind_writes_is_refused_naming_it(folder, name):
    (folder / name).unlink()
    before = {p.name for p in folder.iterdir()}
    result = export(folder, "mat")
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and f"{folder / name}: missing" in result.stderr
    assert leftovers(folder, before) == []


@pytest.mark.parametrize("name, damage, said", [
    ("trace.csv", lambda text: text[:len(text) // 2], "trace.csv: truncated"),
    ("truth.csv", lambda text: text.replace(",STOPPED,", ",STOPPED,x,", 1), "truth.csv: truncated or corrupt CSV"),
    ("trace.csv", lambda text: text.replace("\n1,", "\nx,", 1), "trace.csv: column k holds text"),
    ("can.log", lambda text: text[:len(text) // 3], "can.log: truncated"),
    ("can.log", lambda text: text.replace(" can0 ", " can0 zz", 5), "can.log: "),
    ("summary.json", lambda text: text[:-20], "summary.json: truncated or corrupt JSON"),
    ("config.yaml", lambda text: text.replace("slip_ref: 0.1\n", "slip_ref: 7\n"), "config.yaml: "),
])
def test_a_truncated_or_corrupt_file_is_refused_in_one_line_with_nothing_written(folder, name, damage, said):
    path = folder / name
    path.write_text(damage(path.read_text()))
    before = {p.name for p in folder.iterdir()}
    for fmt in ("mf4", "mat", "parquet"):
        result = export(folder, fmt)
        assert result.returncode == 2, (fmt, result.stderr)
        assert result.stderr.count("\n") == 1 and said in result.stderr, result.stderr
        assert leftovers(folder, before) == []


def test_an_out_that_exists_is_kept_unless_forced(folder):
    target = folder / "mine.mat"
    target.write_text("keep me")
    result = export(folder, "mat", "--out", str(target))
    assert result.returncode == 2 and "exists; give --force" in result.stderr
    assert target.read_text() == "keep me"
    assert export(folder, "mat", "--out", str(target), "--force").returncode == 0
    assert target.read_bytes().startswith(b"MATLAB 5.0 MAT-file")


def test_a_sil_folder_is_refused_naming_what_it_is(tmp_path):
    out = tmp_path / "sil"
    assert run_cli("abs-hil", "simulate", "--no-figures", "--rerun", "off", "--out", str(out)).returncode == 0
    result = export(out, "mat")
    assert result.returncode == 2 and "a SIL run's folder (abs-hil simulate)" in result.stderr
    assert not (out / "run.mat").exists()
