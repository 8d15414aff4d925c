"""Print the README's fault table from the figures the last test run wrote:

    python tests/fault_table.py  (after make test; reads test-output/fault_matrix.json)
"""

import json
from pathlib import Path

data = json.loads((Path(__file__).resolve().parent.parent / "test-output" / "fault_matrix.json").read_text())
print("| fault (seeded) | result | replies missing | of cycles | worst slip RMS | loop overruns |")
print("|---|---|---|---|---|---|")
for case in sorted(data, key=lambda c: (c.split()[0], float(c.split()[1].rstrip("%")))):
    f = data[case]
    result = f["result"].split(";")[0]
    slip = f"{f['slip_rms']:.4f}" if "slip_rms" in f else "-"
    print(f"| {case} | {result} | {f.get('missed_replies', '-')} | {f['cycles']} | {slip} | "
          f"{f.get('loop_missed_cycles', '-')} |")
