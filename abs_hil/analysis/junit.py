"""`--junit FILE`: runs as JUnit XML, what Jenkins, GitLab and GitHub's test reporters read.

One test case per run (it ended as a run should: STOPPED, no fault, no error) and one per
expectation of its `expect:` block (abs_hil/analysis/verdict.py), each failing with the figure and
the bound. Written whole or not at all (the file is renamed into place).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from abs_hil.analysis.verdict import Check
from abs_hil.records.run_folder import UnreadableRunFolder, read_json
from firmware_protocol.files import write_text_atomic


@dataclass(frozen=True)
class Case:
    classname: str
    name: str
    failure: str | None = None   # None: passed
    time_s: float = 0.0


def cases_of_run(run: str, summary: dict) -> list[Case]:
    """The run's own case, then one per expectation."""
    result = str(summary.get("result", "done"))
    ended_well = result == "STOPPED" or ("result" not in summary and "summary_error" not in summary)
    problem = None if ended_well else result
    if summary.get("summary_error"):
        problem = summary["summary_error"]
    cases = [Case(run, "run", problem, float(summary.get("duration_s") or 0.0))]
    for c in (summary.get("verdict") or {}).get("checks", []):
        check = Check(c["name"], c["pass"], c["figure"], c["bound"], c.get("why", ""))
        cases.append(Case(run, f"expect {check.name}", None if check.passed else check.text()))
    return cases


def cases_of_folders(root: Path) -> list[Case]:
    """Every run folder under `root` (a bench's, a soak's or a campaign's), by its name."""
    cases: list[Case] = []
    for path in sorted(root.glob("**/summary.json")):
        try:
            summary = read_json(path)
        except (OSError, UnreadableRunFolder) as exc:
            cases.append(Case(str(path.parent.relative_to(root)), "run", f"summary.json unreadable: {exc}"))
            continue
        cases += cases_of_run(str(path.parent.relative_to(root)), summary)
    return cases


def junit_xml(suite: str, cases: list[Case]) -> str:
    failures = sum(c.failure is not None for c in cases)
    root = ET.Element("testsuites", name="abs-hil", tests=str(len(cases)), failures=str(failures))
    ts = ET.SubElement(root, "testsuite", name=suite, tests=str(len(cases)), failures=str(failures), errors="0",
                       skipped="0", time=f"{sum(c.time_s for c in cases):.3f}")
    for case in cases:
        tc = ET.SubElement(ts, "testcase", classname=case.classname, name=case.name, time=f"{case.time_s:.3f}")
        if case.failure is not None:
            ET.SubElement(tc, "failure", message=case.failure[:200]).text = case.failure
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"


def write_junit(path: Path, suite: str, cases: list[Case]) -> None:
    write_text_atomic(path, junit_xml(suite, cases))
