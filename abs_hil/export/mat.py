"""A run folder as one MATLAB v5 MAT-file (scipy.io): `load run.mat` and plot.

Variables:
- `trace`, `truth`: a struct each, a field per column (a column vector; a text column as a
  char matrix, a row per sample padded with blanks: `cellstr(trace.phase)`), and
  `column_names`, the CSV name beside the field name of each;
- `trace_units`, `truth_units`: the same field names, each its unit ("" for text);
- `frames`: can.log as `t_unix_s`, `id`, `is_extended`, `dlc`, `data` (n x 8 uint8), `is_rx`;
- `config`, `summary`, `run`: config.yaml, summary.json and run.json as structs, with
  names made valid MATLAB identifiers and null as [].

A variable of 2 GiB or more does not fit a v5 file: it is refused before anything is
written, naming MF4 or parquet instead.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import yaml

from abs_hil.records.columns import unit
from abs_hil.records.run_folder import RunFolder

MAT_V5_VARIABLE_BYTES = 2**31 - 1  # v5 stores a variable's size in 32 bits
MATLAB_NAME_LENGTH = 63            # namelengthmax
_INVALID = re.compile(r"[^A-Za-z0-9_]")


class MatTooLarge(ValueError):
    """A variable over the v5 format's size; the message names the formats that take it."""


def matlab_name(name: str, taken: set[str]) -> str:
    """`name` as a valid MATLAB identifier not in `taken` (which it joins)."""
    valid = _INVALID.sub("_", str(name)) or "x"
    if not valid[0].isalpha():
        valid = "x" + valid
    valid = valid[:MATLAB_NAME_LENGTH]
    candidate, n = valid, 1
    while candidate in taken:
        n += 1
        suffix = f"_{n}"
        candidate = valid[:MATLAB_NAME_LENGTH - len(suffix)] + suffix
    taken.add(candidate)
    return candidate


def to_matlab(value: object) -> object:
    """A JSON/YAML value as scipy.io.savemat writes it: dicts as structs with valid names,
    None as [], lists of numbers as vectors, other lists as cell arrays."""
    if value is None:
        return np.zeros((0, 0))
    if isinstance(value, dict):
        taken: set[str] = set()
        return {matlab_name(k, taken): to_matlab(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        if value and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return np.array(value, dtype=float)
        cells = np.empty((len(value),), dtype=object)
        for i, v in enumerate(value):
            cells[i] = to_matlab(v)
        return cells
    return value


def _table(table: dict[str, np.ndarray]) -> tuple[dict, dict]:
    taken = {"column_names"}
    fields, units, names = {}, {}, []
    for column, values in table.items():
        field = matlab_name(column, taken)
        names.append((column, field))
        fields[field] = values.astype(str) if values.dtype.kind in "US" else values  # text: a char matrix
        units[field] = unit(column)
    mapping = np.empty((len(names), 2), dtype=object)
    for i, pair in enumerate(names):
        mapping[i] = pair
    fields["column_names"] = mapping
    return fields, units


def _frames(run: RunFolder) -> dict:
    f = run.frames
    return {"t_unix_s": f.t_unix_s, "id": f.frame_id.astype(np.float64), "is_extended": f.is_extended,
            "dlc": f.dlc, "data": f.data, "is_rx": f.is_rx, "channel": f.channel}


def _nbytes(value: object) -> int:
    if isinstance(value, dict):
        return sum(_nbytes(v) for v in value.values())
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            return sum(_nbytes(v) for v in value.ravel()) + 8 * value.size
        return int(value.nbytes)
    return len(str(value))


def check_fits_v5(variables: dict, limit: int = MAT_V5_VARIABLE_BYTES) -> None:
    for name, value in variables.items():
        size = _nbytes(value)
        if size >= limit:
            raise MatTooLarge(f"{name}: {size / 2**30:.1f} GiB, over MAT v5's 2 GiB a variable; "
                              "export with --to mf4 or --to parquet instead")


def mat_variables(run: RunFolder) -> dict:
    trace, trace_units = _table(run.trace)
    variables: dict = {"trace": trace, "trace_units": trace_units, "frames": _frames(run)}
    if run.truth is not None:
        variables["truth"], variables["truth_units"] = _table(run.truth)
    variables["config"] = to_matlab(yaml.safe_load(run.config_text))
    variables["summary"] = to_matlab(run.summary)
    if run.record is not None:
        variables["run"] = to_matlab(run.record)
    return variables


def write_mat(run: RunFolder, out: Path) -> None:
    import scipy.io
    variables = mat_variables(run)
    check_fits_v5(variables)
    with open(out, "wb") as fh:
        scipy.io.savemat(fh, variables, format="5", long_field_names=True, do_compression=True, oned_as="column")
