"""docs/fault-matrix.md is generated from a test run's records, never edited by hand."""

from helpers import FAULT_GROUPS, FAULT_TABLE, parse_fault_table, render_fault_table, table_rows


def test_the_committed_fault_table_is_exactly_what_the_generator_writes():
    text = FAULT_TABLE.read_text()
    facts, rows = parse_fault_table(text)
    assert render_fault_table(facts, rows) == text
    groups = [FAULT_GROUPS.index(row["group"]) for row in rows]
    assert groups == sorted(groups), "rows out of the generator's group order"
    assert len(rows) >= 40 and set(FAULT_GROUPS) <= {row["group"] for row in rows}


def test_the_generator_orders_rows_by_group_then_order_and_reads_back_what_it_wrote():
    results = {
        "_run": {"machine": "2-core x86_64 Linux 6.18, Python 3.11.7", "date": "2026-12-15", "commit": "abc1234"},
        "config: b": {"group": "config", "case": "b", "expected": "exit 2", "measured": "`x: y`", "figures": {}},
        "loss: late": {"group": "loss", "case": "late", "expected": "STOPPED", "measured": "ok", "figures": {"order": 2}},
        "loss: early": {"group": "loss", "case": "early", "expected": "STOPPED", "measured": "ok",
                        "figures": {"order": 1}},
    }
    rows = table_rows(results)
    assert [r["case"] for r in rows] == ["early", "late", "b"]
    facts, parsed = parse_fault_table(render_fault_table(results["_run"], rows))
    assert facts == results["_run"]
    assert parsed == [{k: r[k] for k in ("group", "case", "expected", "measured")} for r in rows]
