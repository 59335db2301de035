"""Every relative link of the README, docs/ and research/ points to a file or folder the repository has."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md")), *sorted((REPO / "research").glob("*.md"))]
# [text](target) and ![alt](target), the target up to a space (a title may follow) or the closing bracket
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^```.*?^```", re.M | re.S)


def relative_links(page: Path) -> list[str]:
    """The relative link targets of a Markdown page, outside code blocks and without their #anchors."""
    targets = LINK.findall(FENCE.sub("", page.read_text()))
    return [t.split("#")[0] for t in targets if not re.match(r"[a-z][a-z0-9+.-]*:|#", t)]


def test_the_pages_exist_and_link():
    assert (REPO / "docs" / "results.md").is_file() and (REPO / "research" / "README.md").is_file()
    assert relative_links(REPO / "README.md"), "the README links nothing: the pattern is broken"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(page):
    missing = [t for t in relative_links(page) if t and not (page.parent / t).exists()]
    assert not missing, f"{page.relative_to(REPO)} links to what the repository lacks: {missing}"
