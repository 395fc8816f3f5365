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



# The product's own contract is docs/architecture.md: a file outside the repository is no
# reference a reader can follow. The word is built here so that this file does not cite it.
FOREIGN = "DES" + "IGN"
SCANNED = ["shared", "services", "lasp", "tests", "docs", "bench", "examples", "deploy"]
TEXT = {".py", ".md", ".yml", ".yaml", ".json", ".sh", ".toml", ".txt", ".cfg", ".ini"}
ARCH_REF = re.compile(r"architecture\.md#([\w-]+)")


def text_files(root: Path) -> list[Path]:
    """README.md and the text files under the scanned folders of `root`."""
    files = [root / "README.md"] if (root / "README.md").is_file() else []
    for top in SCANNED:
        files += [p for p in sorted((root / top).rglob("*"))
                  if p.is_file() and "__pycache__" not in p.parts
                  and (p.suffix in TEXT or p.name == "Dockerfile")]
    return files


def foreign_citations(root: Path) -> list[str]:
    hits = []
    for path in text_files(root):
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if FOREIGN in line:
                hits.append(f"{path.relative_to(root)}:{n}: {line.strip()[:80]}")
    return hits


def test_no_product_file_cites_a_file_outside_the_repository() -> None:
    hits = foreign_citations(REPO)
    assert not hits, "cite docs/architecture.md#<anchor> instead:\n" + "\n".join(hits)


def test_the_scan_finds_a_citation_in_code_and_docs(tmp_path: Path) -> None:
    (tmp_path / "shared" / "bus").mkdir(parents=True)
    (tmp_path / "shared" / "bus" / "x.py").write_text(f'"""See {FOREIGN} §3."""\n')
    (tmp_path / "deploy").mkdir()
    (tmp_path / "deploy" / "Dockerfile").write_text(f"# {FOREIGN}.md\n")
    (tmp_path / "README.md").write_text("fine\n")
    found = sorted(h.split(":")[0] for h in foreign_citations(tmp_path))
    assert found == ["deploy/Dockerfile", "shared/bus/x.py"]
    assert {p.name for p in text_files(REPO)} >= {"README.md", "pump.py", "architecture.md"}


def test_every_architecture_anchor_cited_in_code_exists() -> None:
    """A `docs/architecture.md#<anchor>` in a docstring or comment is a link too."""
    have = anchors(REPO / "docs" / "architecture.md")
    cited, broken = 0, []
    for path in text_files(REPO):
        for anchor in ARCH_REF.findall(path.read_text(errors="replace")):
            cited += 1
            if anchor not in have:
                broken.append(f"{path.relative_to(REPO)}: #{anchor}")
    assert cited >= 10  # the scan sees the citations (a wrong root would pass vacuously)
    assert not broken, "no such heading in docs/architecture.md: " + "; ".join(broken)
