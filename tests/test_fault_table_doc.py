"""docs/fault-matrix.md is generated from a test run's records, never edited by hand, and
only from a whole test run that passed, each row with the name of the test that passed."""

import json
import subprocess
import sys
from types import SimpleNamespace

from helpers import (
    FAULT_GROUPS,
    FAULT_TABLE,
    PENDING_ROWS,
    ROOT,
    parse_fault_table,
    render_fault_table,
    settle_rows,
    table_rows,
)


def test_the_committed_fault_table_is_exactly_what_the_generator_writes():
    text = FAULT_TABLE.read_text()
    facts, rows, excused = parse_fault_table(text)
    assert render_fault_table(facts, rows, excused) == text
    groups = [FAULT_GROUPS.index(row["group"]) for row in rows]
    assert groups == sorted(groups), "rows out of the generator's group order"
    assert len(rows) >= 40 and all(row["test"].startswith("`test_") and "::" in row["test"] for row in rows)


def test_the_generator_orders_rows_by_group_then_order_and_reads_back_what_it_wrote():
    results = {
        "_run": {"machine": "2-core x86_64 Linux 6.18, Python 3.11.7", "date": "2026-12-15", "commit": "abc1234"},
        "config: b": {"group": "config", "case": "b", "expected": "exit 2", "measured": "`x: y`", "figures": {},
                      "test": "`test_c.py::test_b`"},
        "loss: late": {"group": "loss", "case": "late", "expected": "STOPPED", "measured": "ok",
                       "figures": {"order": 2}, "test": "`test_l.py::test_late`"},
        "loss: early": {"group": "loss", "case": "early", "expected": "STOPPED", "measured": "ok",
                        "figures": {"order": 1}, "test": "`test_l.py::test_early`"},
    }
    rows = table_rows(results)
    assert [r["case"] for r in rows] == ["early", "late", "b"]
    for excused in ([], ["SIGINT in ABS: FAULT ... (the witness on CPU 1 woke 98.8 ms late)"]):
        facts, parsed, back = parse_fault_table(render_fault_table(results["_run"], rows, excused))
        assert facts == results["_run"] and back == excused
        assert parsed == [{k: r[k] for k in ("group", "case", "expected", "measured", "test")} for r in rows]


def report(nodeid: str, when: str, outcome: str):
    return SimpleNamespace(nodeid=nodeid, when=when, passed=outcome == "passed", failed=outcome == "failed",
                           skipped=outcome == "skipped")


def test_only_a_passed_tests_rows_reach_the_table(tmp_path):
    results = tmp_path / "fault_matrix.json"
    row = {"group": "loss", "expected": "e", "measured": "m", "figures": {}}
    for nodeid, outcome in (("tests/test_a.py::test_passes", "passed"), ("tests/test_a.py::test_fails", "failed"),
                            ("tests/test_a.py::test_skips", "skipped")):
        PENDING_ROWS[nodeid] = [{**row, "case": nodeid.rsplit("_", 1)[1]}]  # recorded before its asserts
        settle_rows(report(nodeid, "setup", "passed"), results)
        settle_rows(report(nodeid, "call", outcome), results)
    written = json.loads(results.read_text())
    assert list(written) == ["loss: passes"] and written["loss: passes"]["test"] == "`test_a.py::test_passes`"
    assert not PENDING_ROWS


def test_make_fault_table_refuses_a_failed_partial_or_floor_skipped_test_run(tmp_path):
    """Run against a copy of the results, so the real run's are not touched."""
    script = tmp_path / "fault_table.py"
    script.write_text((ROOT / "tests" / "fault_table.py").read_text())
    code = ("import sys, json, pathlib; sys.path.insert(0, {tests!r}); import helpers; "
            "helpers.FAULT_RESULTS = pathlib.Path({res!r}); helpers.FAULT_TABLE = pathlib.Path({table!r}); "
            "sys.argv = ['fault_table.py']; exec(open({script!r}).read())")
    row = {"group": "loss", "case": "c", "expected": "e", "measured": "m", "figures": {}, "test": "`test_x.py::t`"}
    facts = {"machine": "m", "date": "2026-12-17", "commit": "abc1234"}
    cases = {"partial": ({"exit_status": 0, "failed": [], "whole_suite": False}, "partial test run"),
             "failed": ({"exit_status": 1, "failed": ["tests/test_x.py::t"], "whole_suite": True},
                        "failed (tests/test_x.py::t)"),
             "floor": ({"exit_status": 0, "failed": [], "whole_suite": True,
                        "skipped_for_the_floor": ["tests/test_x.py::t"]}, "skipped 1 realtime tests"),
             "unfinished": (None, "no session record")}
    for name, (session, said) in cases.items():
        res, table = tmp_path / f"{name}.json", tmp_path / f"{name}.md"
        data = {"_run": facts, "loss: c": row, **({"_session": {**session, "excused_runs": []}} if session else {})}
        res.write_text(json.dumps(data))
        result = subprocess.run([sys.executable, "-c", code.format(tests=str(ROOT / "tests"), res=str(res),
                                                                   table=str(table), script=str(script))],
                                capture_output=True, text=True)
        assert result.returncode == 2 and said in result.stderr and not table.exists(), (name, result.stderr)
    # The one failure allowed: the test that judges the committed table, which this replaces.
    doc_test = "tests/test_fault_table_doc.py::test_the_committed_fault_table_is_exactly_what_the_generator_writes"
    res, table = tmp_path / "doc.json", tmp_path / "doc.md"
    res.write_text(json.dumps({"_run": facts, "loss: c": row, "_session": {
        "exit_status": 1, "failed": [doc_test], "whole_suite": True, "excused_runs": []}}))
    result = subprocess.run([sys.executable, "-c", code.format(tests=str(ROOT / "tests"), res=str(res),
                                                               table=str(table), script=str(script))],
                            capture_output=True, text=True)
    assert result.returncode == 0 and parse_fault_table(table.read_text())[1][0]["test"] == "`test_x.py::t`"
