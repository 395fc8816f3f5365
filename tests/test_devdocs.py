"""docs/development.md's module tables are the modules' docstrings (lasp/devdocs.py): the
page fails here as soon as a module is added, moved, removed or re-described without
`python -m lasp.devdocs`."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from lasp import devdocs


def test_the_module_tables_are_the_docstrings() -> None:
    page = devdocs.REPO / devdocs.PAGE
    text = page.read_text()
    assert devdocs.rendered(text) == text, "stale: run `python -m lasp.devdocs`"
    assert "(no docstring)" not in text  # every module says its job
    for pkg in ("services", "shared/bus", "lasp/launch", "lasp/engines", "lasp/results"):
        assert f"### `{pkg}/`" in text, pkg


def _tree(root: Path) -> Path:
    """A checkout with one package of two modules and the page's markers."""
    (root / "docs").mkdir(parents=True)
    (root / "docs" / "development.md").write_text(
        f"# Layout\n\n{devdocs.BEGIN}\n{devdocs.END}\n\n## Tests\n")
    for top in devdocs.ROOTS:
        (root / top).mkdir()
        (root / top / "__init__.py").write_text(f'"""The {top} package. More."""\n')
    (root / "lasp" / "run.py").write_text('"""Runs things (e.g. a bench). Then more."""\n')
    (root / "lasp" / "grid.py").write_text('"""Grids: points | axes."""\n')
    return root / "docs" / "development.md"


def test_a_new_changed_or_removed_module_makes_the_page_stale(tmp_path: Path) -> None:
    page = _tree(tmp_path)
    assert devdocs.main(["--check", "--root", str(tmp_path)]) == 1  # markers still empty
    assert devdocs.main(["--root", str(tmp_path)]) == 0
    text = page.read_text()
    assert "| `run.py` | Runs things (e.g. a bench) |" in text
    assert "| `grid.py` | Grids: points \\| axes |" in text  # a bar cannot split the row
    assert text.index("### `services/` (imported as `lasp.services`)") < text.index(
        "### `lasp/`") and text.endswith("\n## Tests\n")
    assert devdocs.main(["--check", "--root", str(tmp_path)]) == 0
    for change in (lambda: (tmp_path / "lasp" / "new.py").write_text('"""New."""\n'),
                   lambda: (tmp_path / "lasp" / "run.py").write_text('"""Walks."""\n'),
                   lambda: (tmp_path / "lasp" / "grid.py").unlink()):
        change()
        assert devdocs.main(["--check", "--root", str(tmp_path)]) == 1
        devdocs.main(["--root", str(tmp_path)])
    text = page.read_text()
    assert "| `new.py` | New |" in text and "| `run.py` | Walks |" in text
    assert "grid.py" not in text


def test_the_page_without_its_markers_is_refused() -> None:
    with pytest.raises(ValueError, match="modules: begin"):
        devdocs.rendered("# a page without the markers\n")


def test_the_readmes_where_to_change_table_names_files_that_exist() -> None:
    """README.md's "Where to change what": the five things a newcomer asks about, each
    pointing at files that are there (a file moved without the table fails here)."""
    text = (devdocs.REPO / "README.md").read_text()
    table = text.split("### Where to change what", 1)[1].split("\n\n", 2)[1]
    rows = [r for r in table.splitlines() if r.startswith("| ") and not r.startswith("| to ")]
    assert [r.split("|")[1].strip() for r in rows] == [
        "a compensator (add one)", "a message field", "a training loss", "the scoring rule",
        "a service's wiring"]
    paths = set(re.findall(r"`([\w./<>-]+/[\w.<>-]*)`", table))
    assert len(paths) >= 12
    for path in paths:
        found = list(devdocs.REPO.glob(re.sub(r"<\w+>", "*", path)))
        assert found, f"README.md's where-to-change table names {path}, which is not there"
