"""A run folder as a folder of Apache Parquet files (pyarrow): trace.parquet,
truth.parquet (an emulated run) and frames.parquet, what pandas, polars or DuckDB read.

Each column keeps its CSV name; its unit and description are the field's metadata
(`unit`, `description`), the enum columns are dictionary-encoded text, and each file's
schema metadata holds config.yaml and summary.json (keys `config_yaml`, `summary_json`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from abs_hil.records.columns import HIL_DESCRIPTIONS, TRUTH_DESCRIPTIONS, unit
from abs_hil.records.run_folder import RunFolder


def _table(columns: dict[str, np.ndarray], descriptions: dict[str, str], meta: dict[bytes, bytes]) -> object:
    import pyarrow as pa
    fields, arrays = [], []
    for name, values in columns.items():
        array = pa.array(values.tolist()).dictionary_encode() if values.dtype.kind in "US" else pa.array(values)
        meta_field = {"unit": unit(name), "description": descriptions.get(name, "")}
        fields.append(pa.field(name, array.type, metadata=meta_field))
        arrays.append(array)
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=meta))


def write_parquet(run: RunFolder, out: Path) -> None:
    import pyarrow.parquet as pq
    out.mkdir()
    meta = {b"config_yaml": run.config_text.encode(), b"summary_json": json.dumps(run.summary).encode()}
    pq.write_table(_table(run.trace, HIL_DESCRIPTIONS, meta), out / "trace.parquet")
    if run.truth is not None:
        pq.write_table(_table(run.truth, TRUTH_DESCRIPTIONS, meta), out / "truth.parquet")
    f = run.frames
    frames = {"t_unix_s": f.t_unix_s, "frame_id": f.frame_id, "is_extended": f.is_extended, "dlc": f.dlc,
              **{f"b{i}": f.data[:, i] for i in range(8)}, "is_rx": f.is_rx}
    pq.write_table(_table(frames, {"t_unix_s": "the stamp candump wrote", "is_rx": "received by the controller"},
                          meta), out / "frames.parquet")
