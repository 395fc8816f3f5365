"""Result records and the pages made from them: what a record holds, that the renderers
are deterministic and say what is missing, and that the bench scripts' records name only
figures they measured."""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from lasp.cli import main as lasp
from lasp.launch.provenance import REPO, git_state, machine
from lasp.results.publish import publish, reduce, render, section
from lasp.results.records import (
    BEGIN,
    END,
    RecordError,
    bench_table,
    between,
    bound,
    load_records,
    rendered_readme,
    replace_between,
    script_command,
    verdict,
    write_record,
)

# -- write_record


def test_a_record_holds_the_figures_beside_the_target_with_where_they_came_from(
        tmp_path: Path) -> None:
    target = {"ratio": bound("<=", 1.1, "within 10 %")}
    path = write_record("bench", "bench_x", {"ratio": np.float64(0.98), "n": np.int64(40),
                                             "nested": {"p99 (ms)": float("nan")}},
                        target, "python bench/bench_x.py", tmp_path / "out")
    assert path == tmp_path / "out" / "bench_x.json"
    rec = json.loads(path.read_text())  # strict JSON: no NaN
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", rec["date"])
    assert rec["machine"] == machine()
    assert (rec["commit"], rec["dirty"]) == git_state()
    assert rec["kind"] == "bench" and rec["command"] == "python bench/bench_x.py"
    assert rec["measured"] == {"ratio": 0.98, "n": 40, "nested": {"p99 (ms)": None}}
    assert rec["target"] == {"ratio": {"op": "<=", "value": 1.1, "text": "within 10 %"}}


def test_a_target_on_a_figure_not_measured_or_a_bad_name_is_refused(tmp_path: Path) -> None:
    with pytest.raises(RecordError, match="'p99', which is not measured"):
        write_record("bench", "b", {"p50": 1.0}, {"p99": bound("<", 5, "")}, "c", tmp_path)
    with pytest.raises(RecordError, match="not a bound"):
        write_record("bench", "b", {"p50": 1.0}, {"p50": {"value": 1}}, "c", tmp_path)
    with pytest.raises(RecordError, match="file name"):
        write_record("bench", "../b", {"p50": 1.0}, None, "c", tmp_path)
    with pytest.raises(RecordError, match="op is one of"):
        bound("==", 1.0, "")
    assert not list(tmp_path.iterdir())


def test_the_command_names_the_script_relative_to_the_checkout() -> None:
    script = str(REPO / "bench" / "bench_model.py")
    assert script_command([script, "--record", "a b"]) == (
        ".venv/bin/python bench/bench_model.py --record 'a b'")


def test_a_bound_is_met_missed_or_not_a_number() -> None:
    le = bound("<=", 2.0, "")
    assert (verdict(2.0, le), verdict(2.5, le), verdict(None, le), verdict("x", le)) == (
        "met", "missed", "—", "—")
    assert verdict(3, bound(">", 2, "")) == "met"


# -- the bench table


def test_no_records_yet_says_which_command_makes_one() -> None:
    text = bench_table([])
    assert "No benchmark records yet" in text and "--record bench/results" in text
    assert "lasp results bench-table" in text


def test_the_table_has_a_row_per_figure_its_bound_and_where_each_record_came_from(
        tmp_path: Path) -> None:
    write_record("bench", "b_two", {"p99 (ms)": 6.0, "mode": "a|b"},
                 {"p99 (ms)": bound("<", 5, "the goal")}, "python b2.py", tmp_path)
    write_record("bench", "a_one", {"ratio": 1.04}, {"ratio": bound("<=", 1.1, "ten %")},
                 "python a1.py", tmp_path)
    records = load_records(tmp_path)
    assert [r["name"] for r in records] == ["a_one", "b_two"]  # by file name
    text = bench_table(records)
    assert "| `a_one` | ratio | 1.04 | ≤ 1.1: ten % | met |" in text
    assert "| `b_two` | p99 (ms) | 6 | < 5: the goal | missed |" in text
    assert "|  | mode | a\\|b |  |  |" in text  # a pipe does not break the row
    assert re.search(r"- `a_one`: \d{4}-.*Z, .*, commit `.*`.*; `python a1.py`", text)
    assert text == bench_table(load_records(tmp_path))


def test_the_table_replaces_only_what_lies_between_the_markers(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"# B\n\nintro\n\n{BEGIN}\nold table\n{END}\n\n## After\n")
    write_record("bench", "b", {"x": 1.5}, None, "c", tmp_path / "results")
    text = rendered_readme(readme, tmp_path / "results")
    assert text.startswith("# B\n\nintro\n\n" + BEGIN + "\n| benchmark |")
    assert text.endswith(f"\n{END}\n\n## After\n") and "old table" not in text
    assert "| `b` | x | 1.5 |  |  |" in between(text)
    assert replace_between(text, between(text)) == text  # rebuilding changes nothing
    with pytest.raises(RecordError, match="markers"):
        between("no markers")


# -- docs/results.md


def _result(name: str, failed: bool = False) -> dict:
    method = {"online_mAP": 0.21, "online_NDS": 0.33, "ratio": 0.8, "analysis_only": False,
              "by_speed": {"0-1 m/s": {"mAP": 0.3}}}
    summary = {"processing_ms_p50": 180.0, "processing_ms_p95": 210.0,
               "end_to_end_ms_p50": 190.0, "frame_transport_ms_p50": 2.5, "fps": 1.8,
               "drop_rate": 0.1, "offline_mAP": 0.26, "threads": 1,
               "methods": {"zero-hold": method, "kalman": {**method, "online_mAP": 0.23}}}
    axes = {"cpus": 0.5, "profile": "orin", "net": "local", "net_detail": "loopback",
            "rate": 1.0, "target_fps": 1.8}
    points = [{"id": "p01", "name": "a", "label": "orin", "status": "ok", "error": None,
               "summary": summary, "axes": axes, "run_dir": "runs/x/p01", "logs": "runs/l",
               "exit_codes": {"scorer": 0}, "notes": ["a long launcher note"] * 5,
               "duration_s": 60.0}]
    if failed:
        points.append({"id": "p02", "name": "b", "status": "failed", "error": "boom",
                       "axes": axes, "logs": "runs/x/p02/logs", "run_dir": "runs/x/p02"})
    return {"name": name, "description": "what it asks", "grid_file": f"{name}.yaml",
            "data": "data/synth", "methods": ["zero-hold", "kalman"], "compose": "c.yml",
            "started": "2026-12-21T10:00:00+0000",
            "provenance": {"commit": "fedcba9876543210", "dirty": True, "date": "2026-12-21",
                           "machine": "2 CPUs, test", "command": f"lasp experiment {name}.yaml"},
            "points": points}


def test_the_reduced_record_shows_every_number_the_full_one_does() -> None:
    full = _result("grid", failed=True)
    small = reduce(full)
    assert section(small, "x.png") == section(full, "x.png")
    assert "run_dir" not in small["points"][0] and "compose" not in small
    assert "by_speed" not in small["points"][0]["summary"]["methods"]["kalman"]
    assert len(json.dumps(small)) < len(json.dumps(full))


def test_the_page_is_sorted_by_name_has_no_clock_and_reads_after_the_tables(
        tmp_path: Path) -> None:
    records = tmp_path / "docs" / "results"
    records.mkdir(parents=True)
    for name in ("b_second", "a_first"):
        (records / f"{name}.json").write_text(json.dumps(reduce(_result(name))))
    reading = tmp_path / "reading.md"
    reading.write_text("## Reading\n\nwhy")
    page = tmp_path / "docs" / "results.md"
    text = render(records, page, reading)
    assert text.index("## a_first") < text.index("## b_second")
    assert "(with uncommitted changes)" in text and "| p01 | 0.5 | orin |" in text
    assert text.rstrip().endswith("why")
    assert text == render(records, page, reading)
    assert "2026-12-21" in text and "results_archive.md" in text


def test_an_empty_page_names_the_command_that_adds_an_experiment(tmp_path: Path) -> None:
    reading = tmp_path / "reading.md"
    reading.write_text("## Reading of tables not on the page")
    text = render(tmp_path / "none", tmp_path / "results.md", reading)
    assert "lasp results publish runs/experiments/NAME" in text
    assert "[results_archive.md](results_archive.md)" in text
    assert "Reading" not in text  # nothing for it to read


def test_publishing_again_replaces_the_record_and_keeps_the_others(tmp_path: Path) -> None:
    out = tmp_path / "docs" / "results.md"
    for name in ("one", "two"):
        folder = tmp_path / "runs" / name
        folder.mkdir(parents=True)
        (folder / "experiment.json").write_text(json.dumps(_result(name)))
        (folder / "paper.png").write_bytes(b"png")
        publish([folder], out)
    first = out.read_text()
    assert "## one" in first and "## two" in first
    assert "![one](results/one.png)" in first
    folder = tmp_path / "runs" / "one"
    (folder / "paper.png").unlink()
    publish([folder], out)
    assert not (tmp_path / "docs" / "results" / "one.png").exists()  # no stale plot kept
    assert "![one]" not in out.read_text() and "![two](results/two.png)" in out.read_text()


# -- the command line


def test_render_and_bench_table_check_say_when_a_file_is_stale(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    page, reading = tmp_path / "results.md", tmp_path / "reading.md"
    reading.write_text("r")
    page_args = ["--out", str(page), "--reading", str(reading)]
    assert lasp(["results", "render", "--check", *page_args]) == 1
    assert "lasp results render" in capsys.readouterr().err
    assert lasp(["results", "render", *page_args]) == 0
    assert lasp(["results", "render", "--check", *page_args]) == 0
    readme = tmp_path / "README.md"
    readme.write_text(f"x\n{BEGIN}\n{END}\n")
    table_args = ["--readme", str(readme), "--records", str(tmp_path / "bench")]
    assert lasp(["results", "bench-table", "--check", *table_args]) == 1
    assert lasp(["results", "bench-table", *table_args]) == 0
    assert lasp(["results", "bench-table", "--check", *table_args]) == 0
    assert "No benchmark records yet" in readme.read_text()
    assert lasp(["results", "publish", str(tmp_path / "missing"), *page_args]) == 2


# -- the bench scripts' records (their record functions on made-up results)


def _script(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", REPO / "bench" / f"{name}.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_compensator_record_holds_every_method_to_5_ms(tmp_path: Path) -> None:
    bench = _script("bench_compensator")
    stats = {"n": 10, "p50_ms": 0.1, "p99_ms": 0.3, "max_ms": 0.4}
    results = [{"method": m, "predict": stats, "update": stats} for m in ("zero-hold", "kalman")]
    args = type("A", (), {"boxes": 200, "ticks": 3000, "record": str(tmp_path)})
    bench.record(results, args)
    rec = json.loads((tmp_path / "bench_compensator.json").read_text())
    assert set(rec["target"]) == {"zero-hold predict p99 (ms)", "kalman predict p99 (ms)"}
    assert "| met |" in bench_table([rec])


def test_the_throttle_and_transport_records_bound_their_default_paths(tmp_path: Path,
                                                                      monkeypatch) -> None:
    monkeypatch.setattr(sys, "argv", ["bench/bench_throttle.py", "--record", str(tmp_path)])
    throttle = _script("bench_throttle")
    row = {"period_us": 10_000, "threads": 1, "proc_p50_ms": 40.0, "jitter": 1.1,
           "recv_p99_ms": 0.9, "jitter_rel": 1.0, "ratio_1cpu": 4.1}
    rows = [{**row, "share": None, "scope": "-"},
            *({**row, "share": s, "scope": sc} for s in (0.25, 0.5)
              for sc in ("child", "child-free", "thread"))]
    throttle.record({"work": {"workload": "mm", "items": 40}, "rows": rows}, 10_000,
                    str(tmp_path))
    rec = json.loads((tmp_path / "bench_throttle.json").read_text())
    assert len(rec["target"]) == 6 and rec["command"].endswith(f"--record {tmp_path}")
    assert rec["measured"]["child, 0.25 CPU: |item p50 x share / unthrottled - 1|"] == (
        pytest.approx(0.025))
    transport = _script("bench_transport")
    pct = {"n": 5, "p50": 100.0, "p99": 200.0}
    run = {"shared_memory": True, "hz": 50.0,
           "paths_us": {p: pct for p in transport.PATHS},
           "jitter_us": {"pre-encode": {"wake": {"n": 9, "p99": 40.0}},
                         "sleep": {"wake": {"n": 0}}}}
    transport.record([run, {**run, "shared_memory": False, "jitter_us": {}}], str(tmp_path))
    rec = json.loads((tmp_path / "bench_transport.json").read_text())
    assert "shm off, 50 Hz: lib / bare p99" in rec["target"]
    assert "shm off, 50 Hz: cb / bare p50" not in rec["measured"]
    assert rec["measured"]["shm on, 50 Hz: 12 Hz loop [sleep] wake lateness p99 (us)"] is None
    assert len(rec["target"]) == 6 + 2 + 1
