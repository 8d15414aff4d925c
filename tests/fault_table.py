"""Write docs/fault-matrix.md from the figures the last test run recorded:

    make fault-table   (after make test; reads test-output/fault_matrix.json)
"""

import json
import sys

from helpers import FAULT_RESULTS, FAULT_TABLE, render_fault_table, table_rows  # this script's folder is on sys.path

if not FAULT_RESULTS.exists():
    sys.exit(f"fault_table: {FAULT_RESULTS} is missing; run make test first")
results = json.loads(FAULT_RESULTS.read_text())
rows = table_rows(results)
if not rows:
    sys.exit(f"fault_table: {FAULT_RESULTS} has no rows; run make test first")
FAULT_TABLE.write_text(render_fault_table(results["_run"], rows))
print(f"wrote {len(rows)} rows to {FAULT_TABLE}")
