"""The README and docs/ link only to files that exist, and the README stays short."""

import re

import pytest

from helpers import ROOT

DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("doc", DOCS, ids=[d.name for d in DOCS])
def test_every_relative_link_points_at_a_file_of_the_repository(doc):
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", doc.read_text()):
        if "://" not in target:
            assert (doc.parent / target).exists(), f"{doc.name}: {target}"


def test_the_readme_is_at_most_about_150_lines():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 150
