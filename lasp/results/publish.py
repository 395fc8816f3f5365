"""docs/results.md from committed experiment records: every table as the experiment wrote it.

Experiment folders (runs/experiments/NAME) are not committed, so `lasp results publish`
copies each one's experiment.json, less the per-run detail the page does not show, to
docs/results/NAME.json (its paper plot to docs/results/NAME.png) and rebuilds the page
from every record there. `lasp results render` rebuilds the page from those records
alone; the output depends on nothing else (sorted by name, no clock), so
tests/test_results_pages.py can fail when the committed page is stale.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

from lasp.experiment.paper import paper_table
from lasp.experiment.report import table

from .records import read_json_folder, replace_between

# Per-run detail the page does not show and a committed copy need not carry: where the
# run's files were, exit codes, launcher notes, network placement; per-speed breakdowns.
_DROP_POINT = ("run_dir", "exit_codes", "notes", "qdiscs", "hosts")
_DROP_METHOD = ("by_speed",)
_DROP_TOP = ("compose",)
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
ARCHIVE = "results_archive.md"


class PublishError(ValueError):
    """An experiment folder cannot be published (the message says which and why)."""


def _load(folder: Path) -> dict:
    path = folder / "experiment.json"
    try:
        result = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise PublishError(f"{path}: not an experiment's result ({exc})") from None
    if not isinstance(result, dict) or not _NAME.fullmatch(str(result.get("name", ""))):
        raise PublishError(f"{path}: not an experiment's result (no usable name)")
    return result


def reduce(result: dict) -> dict:
    """The experiment as the page needs it: every number it shows, no per-run detail."""
    out = {k: v for k, v in result.items() if k not in _DROP_TOP}
    points = []
    for p in result.get("points", []):
        q = {k: v for k, v in p.items() if k not in _DROP_POINT}
        s = p.get("summary")
        if isinstance(s, dict) and isinstance(s.get("methods"), dict):
            q["summary"] = {**s, "methods": {
                m: {k: v for k, v in e.items() if k not in _DROP_METHOD}
                for m, e in s["methods"].items()}}
        points.append(q)
    out["points"] = points
    return out


def section(result: dict, plot_name: str | None) -> list[str]:
    """One experiment: title, provenance, the paper table (or the run table), the plot."""
    prov = result.get("provenance") or {}
    n_ok = sum(p["status"] == "ok" for p in result["points"])
    lines = [f"## {result['name']}", ""]
    if result.get("description"):
        lines += [result["description"].strip(), ""]
    lines += [
        f"`{prov.get('command') or 'lasp experiment ' + result['grid_file']}` — "
        f"{prov.get('date', result.get('started', '?'))}, {prov.get('machine', '?')}, commit "
        f"`{(prov.get('commit') or '?')[:10]}`"
        + (" (with uncommitted changes)" if prov.get("dirty") else "")
        + f"; {n_ok} of {len(result['points'])} runs completed.",
        "",
    ]
    lines += [paper_table(result) if result.get("paper") else table(result), ""]
    if plot_name:
        lines += [f"![{result['name']}]({plot_name})", ""]
    return lines


def load_records(records: Path) -> list[dict]:
    """Every experiment record in the folder, by file name; none if it does not exist.

    Each is rendered here once, so a record the page cannot show fails as a PublishError
    naming its file, never as whatever the table code meets first: the fuzzer
    (tests/test_fuzz.py) found a description that is a number, a point that is not a map
    and figures that are lists end in AttributeError, KeyError or TypeError.
    """
    results = read_json_folder(records, {"name", "points"}, "an experiment record",
                               PublishError)
    for result, path in zip(results, sorted(records.glob("*.json")), strict=True):
        _check_renders(result, path)
    return results


_TEXT_KEYS = ("description", "grid_file", "started", "plot")


def _check_renders(result: dict, path: Path) -> None:
    """`result` is a record :func:`section` can render, or a PublishError says why."""
    def bad(why: str) -> PublishError:
        return PublishError(f"{path}: not an experiment record ({why})")

    if not isinstance(result["name"], str) or not _NAME.fullmatch(result["name"]):
        raise bad("its name is a file name")
    if not isinstance(result["points"], list) or not all(
            isinstance(p, dict) for p in result["points"]):
        raise bad("its points are a list of maps")
    for key in _TEXT_KEYS:
        if result.get(key) is not None and not isinstance(result[key], str):
            raise bad(f"{key} is text")
    prov = result.get("provenance")
    if prov is not None and not (isinstance(prov, dict) and all(
            v is None or isinstance(v, str | bool) for v in prov.values())):
        raise bad("its provenance maps names to text")
    try:  # the tables read nested figures of many shapes: their own errors, named here
        section(result, None)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else ""
        raise bad(f"its tables cannot be made: {type(exc).__name__} {reason}".strip()) from None


def render(records: Path, page: Path, reading: Path | None = None) -> str:
    """The page's text from the records alone (and the reading, after the tables, when
    there are tables for it to read); plots are linked relative to the page."""
    results = load_records(records)
    where = Path(os.path.relpath(records, page.parent)).as_posix()
    lines = ["# Results", ""]
    if results:
        lines += [
            f"Generated by `lasp results render` from the experiment records in [{where}/]"
            f"({where}/) (`lasp results publish runs/experiments/NAME` adds or replaces "
            "one); each table is the experiment's own (`experiment.md` in its folder). The "
            "paper's figure is in brackets where the paper has one; ours come from the "
            "shipped synthetic world on the machine named, so they are compared in shape, "
            "not in value. Results published before the records were kept are in "
            f"[{ARCHIVE}]({ARCHIVE}).", ""]
    else:
        lines += [
            f"Generated by `lasp results render` from the experiment records in `{where}/` "
            "beside this page, of which there are none yet. `lasp experiment "
            "deploy/experiments/NAME.yaml` runs an experiment into runs/experiments/NAME, and "
            "`lasp results publish runs/experiments/NAME` records it there and rebuilds this "
            "page. Earlier results, whose experiment folders were not kept, are in "
            f"[{ARCHIVE}]({ARCHIVE}).", ""]
    for result in results:
        plot = result.get("plot")
        lines += section(result, f"{where}/{plot}" if plot else None)
    if reading is not None and results:
        try:
            lines += [reading.read_text().strip(), ""]
        except OSError as exc:
            raise PublishError(f"{reading}: cannot read ({exc.strerror})") from None
    return "\n".join(lines)


def default_records(page: Path) -> Path:
    """Where a page's records live: the folder of its name beside it (docs/results/)."""
    return page.with_suffix("")


def publish(folders: list[Path], out: Path, reading: Path | None = None,
            records: Path | None = None) -> list[Path]:
    """Record each folder's experiment (and paper.png) in `records`, then rewrite `out`
    from every record there; returns the files written into `records`."""
    records = records or default_records(out)
    loaded = [(f, _load(f)) for f in folders]
    records.mkdir(parents=True, exist_ok=True)
    written = []
    for folder, result in loaded:
        name = result["name"]
        doc = reduce(result)
        doc.pop("plot", None)
        plot = folder / "paper.png"
        if plot.is_file():
            shutil.copyfile(plot, records / f"{name}.png")
            written.append(records / f"{name}.png")
            doc["plot"] = f"{name}.png"
        else:
            (records / f"{name}.png").unlink(missing_ok=True)  # not an older run's plot
        path = records / f"{name}.json"
        path.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
        written.append(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render(records, out, reading))
    return written


HEADLINE = ("<!-- headline: begin -->", "<!-- headline: end -->")
HEADLINE_EXPERIMENT = "paper_table4"  # the paper's Orin setting: every compensator, one stream


def headline(records: Path, name: str = HEADLINE_EXPERIMENT) -> str:
    """The front page's table: one experiment record's paper table with where it came
    from, so the README quotes a published run and no figure typed by hand."""
    found = [r for r in load_records(records) if r["name"] == name]
    if not found:
        raise PublishError(f"{records}: no record of {name} (lasp results publish "
                           f"runs/experiments/{name})")
    result = found[0]
    prov = result.get("provenance") or {}
    return "\n".join([
        f"From `{prov.get('command') or 'lasp experiment'}` ({prov.get('date', '?')}, "
        f"{prov.get('machine', '?')}, commit `{(prov.get('commit') or '?')[:10]}`; "
        f"`lasp results headline` puts it here from the record `{name}.json`):", "",
        paper_table(result)])


def rendered_headline(readme: Path, records: Path) -> str:
    """The README as it should be: its headline table rebuilt from the record."""
    return replace_between(readme.read_text(), headline(records), *HEADLINE)
