"""Write docs/fault-matrix.md from the figures the last test run recorded:

    make fault-table   (after make test; reads test-output/fault_matrix.json)
"""

import json
import sys

from helpers import FAULT_RESULTS, FAULT_TABLE, render_fault_table, table_rows  # this script's folder is on sys.path

TABLE_DOC_TEST = "tests/test_fault_table_doc.py::test_the_committed_fault_table_is_exactly_what_the_generator_writes"


def refuse(why: str) -> None:
    print(f"fault_table: {FAULT_RESULTS}: {why}; nothing written", file=sys.stderr)
    sys.exit(2)


if not FAULT_RESULTS.exists():
    refuse("missing: run make test first")
results = json.loads(FAULT_RESULTS.read_text())
session = results.get("_session")
if session is None:
    refuse("no session record: the test run did not finish")
if not session["whole_suite"]:
    refuse("from a partial test run (a -k, -m, --deselect or path selection, or only one of make test's two "
           "parts), not make test")
# The one test that judges the committed table, not the figures: it fails whenever the
# table's form changed, until this script has written the new one.
failed = [t for t in session["failed"] if t != TABLE_DOC_TEST]
if failed or (session["exit_status"] != 0 and not session["failed"]):
    refuse(f"from a test run that failed ({', '.join(failed) or 'exit status ' + str(session['exit_status'])})")
skipped = session.get("skipped_for_the_floor", [])
if skipped:
    refuse(f"from a test run that skipped {len(skipped)} realtime tests for the machine's transport floor "
           "(tests/transport_floor.py): the table would lack their rows")
rows = table_rows(results)
if not rows:
    refuse("no rows")
FAULT_TABLE.write_text(render_fault_table(results["_run"], rows, session["excused_runs"]))
print(f"wrote {len(rows)} rows to {FAULT_TABLE}")
