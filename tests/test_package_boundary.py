"""abs_hil and rig_sim never import each other; only sil_harness composes them."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def imported_packages(package: str) -> set[str]:
    names = set()
    for path in (ROOT / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package, forbidden", [
    ("abs_hil", {"rig_sim", "sil_harness"}),
    ("rig_sim", {"abs_hil", "sil_harness"}),
    ("firmware_protocol", {"abs_hil", "rig_sim", "sil_harness"}),
])
def test_package_does_not_import(package, forbidden):
    assert not imported_packages(package) & forbidden
