"""Every relative link of the README and the docs leads somewhere: the file exists and, for
`page.md#anchor`, the page has a heading with that anchor (GitHub's rule: lower case,
punctuation dropped, spaces as hyphens). The front page sends newcomers through these."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md")),
         *sorted(REPO.glob("*/README.md")), *sorted(REPO.glob("deploy/*/README.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.M | re.S)


def anchors(page: Path) -> set[str]:
    """The heading anchors GitHub makes for a Markdown page."""
    text = FENCE.sub("", page.read_text())
    out = set()
    for title in re.findall(r"^#{1,6}\s+(.+?)\s*$", text, re.M):
        slug = re.sub(r"[^\w\- ]", "", title.strip().lower().replace("`", ""))
        out.add(slug.replace(" ", "-"))
    return out


def relative_links(page: Path) -> list[str]:
    text = FENCE.sub("", page.read_text())
    return [t for t in LINK.findall(text)
            if not re.match(r"^[a-z]+:", t) and not t.startswith("#!")]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(page: Path) -> None:
    broken = []
    for target in relative_links(page):
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target}: no heading with that anchor in {dest.name}")
    assert not broken, f"{page.relative_to(REPO)}: " + "; ".join(broken)


def test_the_anchor_rule_follows_github() -> None:
    page = REPO / "docs" / "deploy.md"
    assert {"docker-swarm-one-node", "faults-under-the-engine", "kubernetes"} <= anchors(page)
