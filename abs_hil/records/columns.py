"""What each column of a run folder's traces means, for the exports (MF4 channel units and
comments, the MAT units struct, parquet field metadata): derived from the row types' own
tables, abs_hil/records/rows.py's HIL_COLUMNS and firmware_protocol/truth.py's TRUTH_COLUMNS.
"""

from __future__ import annotations

from abs_hil.records.rows import ENUMS, HIL_COLUMNS
from firmware_protocol.truth import TRUTH_COLUMNS

HIL_DESCRIPTIONS = {name: column.text for name, column in HIL_COLUMNS.items()}
TRUTH_DESCRIPTIONS = {name: column.text for name, column in TRUTH_COLUMNS.items()}
# The text columns of each trace: the enum names the CSV holds.
HIL_TEXT_COLUMNS = tuple(ENUMS)
TRUTH_TEXT_COLUMNS = ("state", "road")


def unit(column: str) -> str:
    """The column's unit ("" for a text or flag column), in either trace: a name both traces
    have (brake_duty, t_s, cpu_s) has the same unit in both."""
    found = HIL_COLUMNS.get(column) or TRUTH_COLUMNS.get(column)
    return found.unit if found is not None else ""
