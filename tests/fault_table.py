"""Print the README's fault table from the figures the last test run wrote:

    python tests/fault_table.py  (after make test; reads test-output/fault_matrix.json)
"""

import json
import sys

from helpers import FAULT_GROUPS, FAULT_RESULTS  # this script's folder is on sys.path

if not FAULT_RESULTS.exists():
    sys.exit(f"fault_table: {FAULT_RESULTS} is missing; run make test first")
rows = json.loads(FAULT_RESULTS.read_text()).values()
print("| fault | expected | measured in this run |")
print("|---|---|---|")
for row in sorted(rows, key=lambda r: (FAULT_GROUPS.index(r["group"]), r["figures"].get("order", 0), r["case"])):
    print(f"| {row['case']} | {row['expected']} | {row['measured']} |")
