"""The logger's file sinks write what the standard tools write and read."""

import can
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from abs_hil.records.frame_rows import EXTENDED_ID_FLAG, frame_row
from abs_hil.runtime.logger import CanLog

frames = st.lists(st.tuples(
    st.floats(0.0, 1e4), st.sampled_from([0.0, 1.5e9]), st.integers(0, 0x7FF) | st.integers(0, 0x1FFF_FFFF).map(
        lambda i: i | EXTENDED_ID_FLAG), st.booleans(), st.binary(max_size=8)), min_size=1, max_size=40)


@settings(max_examples=60, deadline=None)
@given(frames, st.sampled_from(["can0", "vcan0", "0"]))
def test_can_log_is_line_for_line_what_python_cans_writer_writes_and_reads_back(tmp_path_factory, rows, channel):
    out = tmp_path_factory.mktemp("canlog")
    wall_minus_mono = 1.7e9
    log = CanLog(out, channel, wall_minus_mono)
    block = np.array([frame_row(t_mono, fid, data, is_rx, t_kernel) for t_mono, t_kernel, fid, is_rx, data in rows])
    log.write(block[: len(block) // 2])
    log.write(block[len(block) // 2:])
    log.close()

    reference = out / "reference.log"
    writer = can.CanutilsLogWriter(str(reference), channel=channel)
    for t_mono, t_kernel, fid, is_rx, data in rows:
        writer.on_message_received(can.Message(
            timestamp=t_kernel if t_kernel > 0.0 else t_mono + wall_minus_mono, arbitration_id=fid & ~EXTENDED_ID_FLAG,
            is_extended_id=bool(fid & EXTENDED_ID_FLAG), is_rx=is_rx, dlc=len(data), data=data))
    writer.stop()
    assert (out / "can.log").read_text() == reference.read_text()
    read = list(can.CanutilsLogReader(str(out / "can.log")))
    assert [(m.arbitration_id, m.is_extended_id, m.is_rx, bytes(m.data)) for m in read] == \
        [(fid & ~EXTENDED_ID_FLAG, bool(fid & EXTENDED_ID_FLAG), is_rx, data) for _t, _k, fid, is_rx, data in rows]
