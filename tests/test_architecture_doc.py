"""docs/architecture.md names every module of the four packages, and only modules that exist."""

import re

from helpers import ROOT

PACKAGES = ("abs_hil", "firmware_protocol", "rig_sim", "sil_harness")
DOC = ROOT / "docs/architecture.md"


def _modules() -> set[str]:
    return {str(p.relative_to(ROOT)) for pkg in PACKAGES for p in (ROOT / pkg).glob("*.py")
            if p.name != "__init__.py"}


def _named_in_doc() -> set[str]:
    return set(re.findall(r"`((?:%s)/[a-z_0-9]+\.py)`" % "|".join(PACKAGES), DOC.read_text()))


def test_the_architecture_doc_names_every_module():
    assert sorted(_modules() - _named_in_doc()) == []


def test_every_module_the_architecture_doc_names_exists():
    assert sorted(_named_in_doc() - _modules()) == []
