"""The direction of imports: abs_hil and rig_sim never import each other (only sil_harness
composes them), and inside abs_hil each room imports only the rooms below it."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# abs_hil's top-level modules, which every room may use (they import only the law and each other).
SHARED = {"config", "endings", "exitcodes", "logs", "plugins", "provenance"}
# What each room of abs_hil may import besides SHARED and itself.
ROOM_MAY_IMPORT = {
    "control": set(),                                  # the law: pure math, nothing of the runtime
    **{name: {"control"} for name in SHARED},
    "safety": {"control"},
    "records": {"control", "safety"},                  # the rows name the law's and the supervisor's types
    "analysis": {"control", "records", "safety.supervisor"},  # reads records, never a live cycle
    "export": {"records"},
    "runtime": {"control", "safety", "records", "analysis"},  # a run writes its own summary at the end
    "series": {"control", "safety", "records", "analysis", "runtime"},
    "commands": {"control", "safety", "records", "analysis", "export", "runtime", "series"},
    "cli": {"commands"},
    "__init__": set(),
}
# The one module that runs a cycle outside the loop: replay, the recorded frames through it offline.
EXCEPTIONS = {("abs_hil/analysis/replay.py", "safety.cycle")}


def imports(path: Path) -> list[tuple[str, int]]:
    """(module, level) of every import in the file, function-local ones included."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(a.name, 0) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.module == "abs_hil":
                found += [(f"abs_hil.{a.name}", 0) for a in node.names]
            else:
                found.append((node.module or "", node.level))
    return found


def imported_packages(package: str) -> set[str]:
    return {name.split(".")[0] for path in (ROOT / package).rglob("*.py") for name, level in imports(path)
            if level == 0}


@pytest.mark.parametrize("package, forbidden", [
    ("abs_hil", {"rig_sim", "sil_harness"}),
    ("rig_sim", {"abs_hil", "sil_harness"}),
    ("firmware_protocol", {"abs_hil", "rig_sim", "sil_harness"}),
])
def test_package_does_not_import(package, forbidden):
    assert not imported_packages(package) & forbidden


def test_each_room_of_abs_hil_imports_only_the_rooms_below_it():
    wrong = []
    for path in sorted((ROOT / "abs_hil").rglob("*.py")):
        rel = path.relative_to(ROOT / "abs_hil")
        room = rel.parts[0] if len(rel.parts) > 1 else rel.stem
        allowed = ROOM_MAY_IMPORT[room] | SHARED | {room}
        for name, level in imports(path):
            if level:  # a relative import would hide its target from this test
                wrong.append(f"{path.relative_to(ROOT)}: a relative import (write abs_hil.<room>.<module>)")
                continue
            parts = name.split(".")
            if parts[0] != "abs_hil" or len(parts) < 2:
                continue
            target, target_module = parts[1], ".".join(parts[1:3])
            if (target not in allowed and target_module not in allowed
                    and (str(path.relative_to(ROOT)), target_module) not in EXCEPTIONS):
                wrong.append(f"{path.relative_to(ROOT)} imports {name}")
    assert wrong == []


def test_every_room_is_in_the_table():
    rooms = {p.name for p in (ROOT / "abs_hil").iterdir() if (p / "__init__.py").exists()}
    top = {p.stem for p in (ROOT / "abs_hil").glob("*.py")}
    assert rooms | top == set(ROOM_MAY_IMPORT)


def test_a_test_module_imports_helpers_never_another_test_module():
    wrong = [f"{path.name} imports {name}" for path in sorted((ROOT / "tests").glob("test_*.py"))
             for name, _level in imports(path) if name.split(".")[-1].startswith("test_")]
    assert wrong == []
