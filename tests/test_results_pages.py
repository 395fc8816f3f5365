"""The generated pages are what their committed records give: docs/results.md from
docs/results/*.json (+ docs/results_reading.md), bench/README.md's table from
bench/results/*.json, the README's headline from the Table IV record. When one fails,
rebuild it: `lasp results render` (after `lasp results publish` for a new experiment),
`lasp results bench-table` or `lasp results headline`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from lasp.results.publish import load_records, render
from lasp.results.records import between, rendered_readme, write_record

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "results.md"
READING = REPO / "docs" / "results_reading.md"
RECORDS = REPO / "docs" / "results"
README = REPO / "bench" / "README.md"
BENCH_RECORDS = REPO / "bench" / "results"


def page_is_current(records: Path, page: Path, reading: Path) -> bool:
    """The check the test makes, also run on a changed copy below to show it can fail."""
    return page.read_text() == render(records, page, reading)


def table_is_current(readme: Path, records: Path) -> bool:
    return between(readme.read_text()) == between(rendered_readme(readme, records))


def test_docs_results_md_is_what_docs_results_json_give() -> None:
    assert page_is_current(RECORDS, PAGE, READING), (
        "docs/results.md is stale: `lasp results render` rebuilds it from docs/results/")


def test_every_plot_the_page_links_is_committed_beside_its_record() -> None:
    for result in load_records(RECORDS):
        if result.get("plot"):
            assert (RECORDS / result["plot"]).is_file(), result["name"]


def test_the_bench_table_is_what_bench_results_json_give() -> None:
    assert table_is_current(README, BENCH_RECORDS), (
        "bench/README.md's table is stale: `lasp results bench-table` rebuilds it")


def _experiment(name: str, mAP: float) -> dict:
    summary = {"processing_ms_p50": 180.0, "processing_ms_p95": 200.0,
               "end_to_end_ms_p50": 190.0, "frame_transport_ms_p50": 2.0, "fps": 1.8,
               "drop_rate": 0.1, "offline_mAP": 0.25,
               "methods": {"zero-hold": {"online_mAP": mAP, "online_NDS": 0.3, "ratio": 0.8}}}
    return {"name": name, "grid_file": f"deploy/experiments/{name}.yaml",
            "methods": ["zero-hold"],
            "provenance": {"commit": "0123456789ab", "dirty": False, "date": "2026-12-21",
                           "machine": "2 CPUs", "command": f"lasp experiment {name}.yaml"},
            "points": [{"id": "p01", "name": "a", "status": "ok", "summary": summary,
                        "axes": {"cpus": 1.0, "profile": "orin", "net": "local",
                                 "rate": 1.0}}]}


def test_the_page_check_fails_on_a_copy_with_a_changed_number(tmp_path: Path) -> None:
    docs = tmp_path / "docs"
    if RECORDS.is_dir():
        shutil.copytree(RECORDS, docs / "results")
    (docs / "results").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(READING, docs / "results_reading.md")
    record = docs / "results" / "zz_check.json"
    record.write_text(json.dumps(_experiment("zz_check", 0.123)))
    page = docs / "results.md"
    page.write_text(render(docs / "results", page, docs / "results_reading.md"))
    assert page_is_current(docs / "results", page, docs / "results_reading.md")
    assert "0.123" in page.read_text()
    record.write_text(record.read_text().replace("0.123", "0.124"))
    assert not page_is_current(docs / "results", page, docs / "results_reading.md")


def test_the_table_check_fails_on_a_copy_with_a_changed_number(tmp_path: Path) -> None:
    bench = tmp_path / "bench"
    if BENCH_RECORDS.is_dir():
        shutil.copytree(BENCH_RECORDS, bench / "results")
    bench.mkdir(exist_ok=True)
    readme = bench / "README.md"
    shutil.copyfile(README, readme)
    path = write_record("bench", "zz_check", {"p99 (ms)": 1.25}, None, "python x.py",
                        bench / "results")
    readme.write_text(rendered_readme(readme, bench / "results"))
    assert table_is_current(readme, bench / "results")
    assert "| 1.25 |" in readme.read_text()
    path.write_text(path.read_text().replace("1.25", "1.5"))
    assert not table_is_current(readme, bench / "results")


def test_the_readme_headline_is_the_published_table_iv(tmp_path: Path) -> None:
    from lasp.results.publish import HEADLINE, rendered_headline

    front = REPO / "README.md"
    assert between(front.read_text(), *HEADLINE) == between(
        rendered_headline(front, RECORDS), *HEADLINE), (
        "README.md's headline is stale: `lasp results headline` rebuilds it")
    # and the check can fail: one changed figure in a copy of the record
    records = tmp_path / "results"
    shutil.copytree(RECORDS, records)
    path = records / "paper_table4.json"
    record = json.loads(path.read_text())
    point = record["points"][0]
    key = next(k for k, v in point["summary"]["methods"]["zero-hold"].items()
               if isinstance(v, float))
    point["summary"]["methods"]["zero-hold"][key] += 0.1
    path.write_text(json.dumps(record))
    assert between(front.read_text(), *HEADLINE) != between(
        rendered_headline(front, records), *HEADLINE)
