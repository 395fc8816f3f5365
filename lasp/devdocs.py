"""docs/development.md's module tables, made from the modules' own docstrings.

Every package of the product (services/, shared/, lasp/ and their subpackages) gets a
table with one row per module: the first sentence of its docstring, which says its job.
So the page cannot miss a module or keep an old description: `python -m lasp.devdocs`
rewrites the part between the page's markers, `--check` writes nothing and exits 1 when
it is stale, and tests/test_devdocs.py fails until the page is rewritten.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PAGE = Path("docs") / "development.md"
# folder -> import name, as pyproject's package-dir maps them
ROOTS = {"services": "lasp.services", "shared": "lasp.shared", "lasp": "lasp"}
BEGIN = "<!-- modules: begin (written by `python -m lasp.devdocs`: edit the docstrings) -->"
END = "<!-- modules: end -->"
_STOP = re.compile(r"\.(?=\s|$)")
_ABBREVIATIONS = ("e.g", "i.e", "etc", "vs", "cf", "Fig", "Eq", "approx")


def summary(path: Path) -> str:
    """The first sentence of a module's docstring (its first paragraph, one line), without
    its full stop; "(no docstring)" when it has none."""
    doc = ast.get_docstring(ast.parse(path.read_text(), str(path)))
    if not doc:
        return "(no docstring)"
    paragraph = " ".join(doc.split("\n\n", 1)[0].split())
    return first_sentence(paragraph).replace("|", "\\|")


def first_sentence(text: str) -> str:
    """`text` up to its first full stop that ends a sentence: outside brackets, not
    after an abbreviation (e.g., Fig.), followed by a space or the end."""
    for stop in _STOP.finditer(text):
        before = text[:stop.start()]
        if before.count("(") > before.count(")") or before.endswith(_ABBREVIATIONS):
            continue
        return before
    return text


def packages(root: Path = REPO) -> list[Path]:
    """Every package folder of the product, relative to `root`: services/, shared/, lasp/
    and the folders under them that hold an __init__.py, each root followed by its own."""
    out = []
    for top in ROOTS:
        found = [p.parent for p in (root / top).rglob("__init__.py")
                 if "__pycache__" not in p.parts]
        out += sorted((p.relative_to(root) for p in found),
                      key=lambda p: (len(p.parts) > 1, p.as_posix()))
    return out


def section(root: Path, package: Path) -> str:
    """One package's heading, its own docstring's first sentence, and its module table."""
    top = package.parts[0]
    imported = f" (imported as `{ROOTS[top]}`)" if len(package.parts) == 1 and top != "lasp" \
        else ""
    rows = [f"| `{p.name}` | {summary(p)} |" for p in sorted((root / package).glob("*.py"))
            if p.name != "__init__.py"]
    lines = [f"### `{package.as_posix()}/`{imported}", "",
             f"{summary(root / package / '__init__.py')}.", "",
             "| module | its job |", "|---|---|", *rows]
    return "\n".join(lines)


def tables(root: Path = REPO) -> str:
    """Every package's section, in the order of `packages`."""
    return "\n\n".join(section(root, p) for p in packages(root))


def rendered(page_text: str, root: Path = REPO) -> str:
    """The page with its generated part rewritten; ValueError without the markers."""
    head, begin, rest = page_text.partition(BEGIN)
    _, end, tail = rest.partition(END)
    if not begin or not end:
        raise ValueError(f"{PAGE} has no {BEGIN!r} ... {END!r}")
    return f"{head}{BEGIN}\n\n{tables(root)}\n\n{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    """Rewrite the page (or, with --check, say whether it is stale: exit 1)."""
    p = argparse.ArgumentParser(prog="python -m lasp.devdocs", description=__doc__)
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 when docs/development.md is stale")
    p.add_argument("--root", type=Path, default=REPO, help="the checkout (default: this one)")
    args = p.parse_args(argv)
    page = args.root / PAGE
    text = page.read_text()
    fresh = rendered(text, args.root)
    if args.check:
        if fresh != text:
            print(f"stale: {page} (`python -m lasp.devdocs` rewrites it)", file=sys.stderr)
            return 1
        return 0
    page.write_text(fresh)
    print(f"wrote the module tables of {page} ({len(packages(args.root))} packages)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
