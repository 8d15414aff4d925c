"""docs/architecture.md names every module of the four packages (their sub-packages too) and
every C file of the firmware, and only ones that exist."""

import re

from helpers import ROOT

PACKAGES = ("abs_hil", "firmware_protocol", "rig_sim", "sil_harness")
DOC = ROOT / "docs/architecture.md"


def _modules() -> set[str]:
    python = {str(p.relative_to(ROOT)) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
              if p.name != "__init__.py"}
    rooms = {p.parent for p in (ROOT / "abs_hil").glob("*/__init__.py")}
    assert len(rooms) >= 7, "abs_hil's rooms were not found: the walk would prove nothing"
    assert all(any(q.name != "__init__.py" for q in room.glob("*.py")) for room in rooms), "an empty room"
    firmware = {str(p.relative_to(ROOT)) for p in (ROOT / "firmware").rglob("*.[ch]")
                if "build" not in p.relative_to(ROOT).parts}  # make firmware-arm's output, not in git
    assert firmware, "no C file under firmware/"  # the walk found the room, or the doc's test proves nothing
    return python | firmware


def _named_in_doc() -> set[str]:
    text = DOC.read_text()
    return (set(re.findall(r"`((?:%s)/[a-z_0-9/]+\.py)`" % "|".join(PACKAGES), text))
            | set(re.findall(r"`(firmware/[a-z_0-9/]+\.[ch])`", text)))


def test_the_architecture_doc_names_every_module():
    assert sorted(_modules() - _named_in_doc()) == []


def test_every_module_the_architecture_doc_names_exists():
    assert sorted(_named_in_doc() - _modules()) == []
