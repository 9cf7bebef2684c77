"""docs/architecture.md carries the design notes word for word, and no doc cites a file
outside the repository."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ARCHITECTURE = ROOT / "docs" / "architecture.md"
SHARED_DESIGN = ROOT.parent / "shared" / "DESIGN.md"
BEGIN, END = "<!-- design-notes: begin -->\n", "<!-- design-notes: end -->"


def _copied_notes() -> str:
    text = ARCHITECTURE.read_text(encoding="utf-8")
    assert text.count(BEGIN) == 1 and text.count(END) == 1
    return text.split(BEGIN, 1)[1].split(END, 1)[0]


@pytest.mark.skipif(not SHARED_DESIGN.is_file(), reason="the shared design notes are not here")
def test_the_copy_equals_the_shared_design_notes():
    assert _copied_notes() == SHARED_DESIGN.read_text(encoding="utf-8")


def test_the_copy_holds_the_conventions():
    notes = _copied_notes()
    for heading in ("## LED safety invariants", "## Conventions", "## The solve command"):
        assert heading in notes


def test_no_doc_cites_a_file_outside_the_repository():
    docs = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
            *sorted((ROOT / "hardware").glob("*.md"))]
    for doc in docs:
        text = doc.read_text(encoding="utf-8")
        if doc == ARCHITECTURE:
            text = text.split(BEGIN, 1)[0]
        assert "../shared" not in text, doc
        cited = re.findall(r"\]\(([^)#]+)", text)
        for target in cited:
            if "://" in target or target.startswith("mailto:"):
                continue
            assert (doc.parent / target).resolve().is_relative_to(ROOT), (doc, target)
            assert (doc.parent / target).exists(), (doc, target)
        assert "DESIGN.md" not in text, f"{doc.name} cites DESIGN.md: cite docs/architecture.md"
