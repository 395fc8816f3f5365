"""The paper's experiments as files: each expands to the runs the paper's table needs, the
playback rate is chosen from the host's compute, and the paper table puts ours beside theirs."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from lasp.experiment.dilation import HEADROOM, RATE_STEP, choose_rate, profile_floor_ms
from lasp.experiment.dilation_plan import Dilations, target_fps
from lasp.experiment.grid import GridError, load_grid, points
from lasp.experiment.paper import paper_rows, paper_table
from lasp.experiment.run import point_env
from lasp.shared.profiles import load_profile

REPO = Path(__file__).resolve().parents[1]
EXPERIMENTS = REPO / "deploy" / "experiments"


def test_table2_pairs_each_platform_baseline_rate_with_lasps() -> None:
    grid = load_grid(EXPERIMENTS / "paper_table2.yaml")
    pts = {p.name: p for p in points(grid)}
    assert len(pts) == 6
    for platform, fps_base, fps_lasp in (("rtx3090", 26.1, 24.3), ("gtx1060", 6.4, 5.9),
                                         ("orin", 2.1, 1.8)):
        base, lasp = pts[f"{platform}-baseline"], pts[f"{platform}-lasp"]
        assert target_fps(base.profile_arg) == fps_base
        assert target_fps(lasp.profile_arg) == fps_lasp
        assert base.vary["LASP_CHECKPOINT"].endswith("lasp_mln_orin.pt") and base.optional
        assert "LASP_CHECKPOINT" not in lasp.vary  # the shipped (ODE) model
    rows = {(r["point"], r["method"]): r for r in grid.paper["rows"]}
    assert rows["orin-lasp", "trajectory"]["paper"]["mAP"] == 0.353
    assert rows["orin-baseline", "zero-hold"]["paper"]["mAP"] == 0.299


def test_table3_is_three_alignments_on_orin_with_trajectories() -> None:
    grid = load_grid(EXPERIMENTS / "paper_table3.yaml")
    pts = points(grid)
    assert {p.profile for p in pts} == {"orin"}
    ckpts = [p.vary.get("LASP_CHECKPOINT", "") for p in pts]
    assert [Path(c).name for c in ckpts[:3]] == [
        "lasp_none_orin.pt", "lasp_mln_orin.pt", "lasp_ode_orin.pt"]
    assert {r["method"] for r in grid.paper["rows"]} == {"trajectory"}
    assert grid.paper["columns"] == ["mAP", "mATE", "mASE", "mAOE", "mAAE"]


def test_table4_runs_every_compensator_on_one_orin_stream_plus_the_faster_platforms() -> None:
    grid = load_grid(EXPERIMENTS / "paper_table4.yaml")
    pts = {p.name: p for p in points(grid)}
    assert target_fps(pts["lasp-orin"].profile_arg) == 1.8
    assert target_fps(pts["accelerated"].profile_arg) == 3.4
    assert pts["forecasting"].optional
    by_label = {r["label"]: r for r in grid.paper["rows"]}
    assert {r["point"] for r in grid.paper["rows"]} == set(pts)
    assert by_label["velocity-based"]["method"] == "constant-velocity"
    oracle = [r for r in grid.paper["rows"] if r["method"] == "oracle"]
    assert len(oracle) == 1 and "analysis only" in oracle[0]["label"]


def test_fig2_latencies_are_1000_over_the_streaming_rate() -> None:
    grid = load_grid(EXPERIMENTS / "paper_fig2.yaml")
    rates = [12, 6, 4, 3, 2, 1.5, 1]
    pts = points(grid)
    assert [target_fps(p.profile_arg) for p in pts] == rates
    for p, hz in zip(pts, rates, strict=True):
        assert load_profile(p.profile_arg).median_ms == pytest.approx(1000.0 / hz)
    assert grid.paper["figure"] == "rate"


def test_a_profile_faster_than_the_host_is_played_slower_and_a_slow_one_in_real_time() -> None:
    rtx, orin = load_profile("rtx3090"), load_profile("orin")
    slow = choose_rate(rtx, 123.0)
    floor = profile_floor_ms(rtx)
    # in data time the padded latency covers the compute with headroom...
    assert 123.0 * HEADROOM * slow.rate <= floor
    # ...at the fastest rate of the RATE_STEP grid that does: one step faster would not
    assert slow.rate == pytest.approx(round(slow.rate / RATE_STEP) * RATE_STEP)
    assert 123.0 * HEADROOM * (slow.rate + RATE_STEP) > floor
    # by hand: the 3090's fast tail is under its 41.15 ms median, and 123 ms x 1.5 = 184.5 ms,
    # so the rate is below 41.15 / 184.5 = 0.223, and not far below (the tail is no freak)
    assert 0.15 <= slow.rate < 41.15 / (123.0 * 1.5)
    assert choose_rate(orin, 123.0).rate == 1.0
    assert choose_rate(rtx, None).rate == 1.0  # nothing measured (a stand-in): real time
    assert "dilation" in slow.describe()


def test_the_stand_in_and_a_file_set_rate_are_never_measured(tmp_path: Path) -> None:
    doc = {"methods": ["zero-hold"], "env": {"LASP_DETECTOR": "replay"},
           "points": [{"name": "fast", "profile": "rtx3090"},
                      {"name": "given", "profile": "rtx3090", "env": {"LASP_RATE": "0.5"}}]}
    path = tmp_path / "g.yaml"
    path.write_text(yaml.safe_dump(doc))
    grid = load_grid(path)
    plan = Dilations(grid, progress=lambda _: None)
    fast, given = points(grid)
    assert plan.for_point(fast, point_env(grid, fast)).rate == 1.0
    assert plan.for_point(given, point_env(grid, given)).rate == 0.5
    assert plan._compute == {}  # no model was timed


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"points": [{"name": "a"}]}, "needs at least a profile"),
        ({"points": [{"profile": "orin", "gpus": 1}]}, "unknown keys ['gpus']"),
        ({"points": [{"profile": "orin"}], "profiles": ["orin"]}, "cannot be crossed"),
        ({"points": [{"name": "a", "profile": "orin"}, {"name": "a", "profile": "orin"}]},
         "names must be unique"),
        ({"points": [{"name": "a", "profile": "orin"}], "dilation": "fast"}, "dilation is auto"),
        ({"points": [{"name": "a", "profile": "orin"}],
          "paper": {"rows": [{"label": "x", "point": "b", "method": "zero-hold"}]}},
         "point 'b' is not one of"),
        ({"points": [{"name": "a", "profile": "orin"}],
          "paper": {"columns": ["speed"], "rows": [{"label": "x", "point": "a",
                                                     "method": "zero-hold"}]}},
         "unknown columns"),
    ],
)
def test_bad_experiment_files_are_refused_with_the_reason(tmp_path: Path, doc: dict,
                                                          message: str) -> None:
    path = tmp_path / "g.yaml"
    path.write_text(yaml.safe_dump({"methods": ["zero-hold"], **doc}))
    with pytest.raises(GridError) as err:
        load_grid(path)
    assert message in str(err.value)


def test_a_missing_checkpoint_is_refused_unless_its_point_is_optional(tmp_path: Path) -> None:
    from lasp.experiment.grid import check_prerequisites

    doc = {"methods": ["zero-hold"],
           "points": [{"name": "a", "profile": "orin", "env": {"LASP_CHECKPOINT": "no.pt"}}]}
    path = tmp_path / "g.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(GridError, match=r"no\.pt does not exist"):
        check_prerequisites(load_grid(path))
    doc["points"][0]["optional"] = True
    path.write_text(yaml.safe_dump(doc))
    check_prerequisites(load_grid(path))


def test_the_paper_table_puts_ours_beside_theirs_and_says_what_is_missing() -> None:
    grid = load_grid(EXPERIMENTS / "paper_table4.yaml")
    summary = {"fps": 1.7, "processing_ms_p50": 560.0, "offline_mAP": 0.26,
               "methods": {m: {"online_mAP": 0.19 + 0.01 * i, "online_NDS": 0.3,
                               "online_mATE": 0.8, "ratio": 0.7}
                           for i, m in enumerate([*grid.methods, "oracle"])}}
    result = {"name": grid.name, "methods": grid.methods, "paper": grid.paper, "points": [
        {"id": "p01", "name": "lasp-orin", "status": "ok", "summary": summary,
         "axes": {"rate": 1.0}},
        {"id": "p02", "name": "accelerated", "status": "failed", "error": "boom"},
        {"id": "p03", "name": "forecasting", "status": "skipped", "error": "not trained"},
    ]}
    rows = {r["label"]: r for r in paper_rows(result)}
    assert rows["zero-hold"]["ours"]["mAP"] == pytest.approx(0.19)
    assert rows["forecasting (labels at t + 556 ms)"]["missing"].startswith("skipped")
    text = paper_table(result)
    assert "| zero-hold | 0.190 (0.304) |" in text
    assert "failed: boom" in text and "skipped: not trained" in text


def test_results_are_published_from_the_experiment_files(tmp_path: Path) -> None:
    import json

    from lasp.results.publish import PublishError, publish, render

    grid = load_grid(EXPERIMENTS / "paper_table3.yaml")
    summary = {"methods": {"trajectory": {"online_mAP": 0.123, "online_mATE": 0.8,
                                          "by_speed": {"0-1": {"mAP": 0.5}}}}}
    folder = tmp_path / "paper_table3"
    folder.mkdir()
    (folder / "experiment.json").write_text(json.dumps({
        "name": grid.name, "description": "d", "grid_file": "g.yaml", "methods": grid.methods,
        "paper": grid.paper, "compose": "runs/x/compose.yml",
        "provenance": {"commit": "abcdef0123456", "dirty": False, "date": "2026-12-20",
                       "machine": "2 CPUs", "command": "lasp experiment g.yaml"},
        "points": [{"id": "p04", "name": "shipped", "status": "ok", "summary": summary,
                    "axes": {"rate": 1.0}, "run_dir": "runs/x", "notes": ["long"]}]}))
    (folder / "paper.png").write_bytes(b"png")
    reading = tmp_path / "reading.md"
    reading.write_text("## Reading\n\nprose")
    out = tmp_path / "docs" / "results.md"
    publish([folder], out, reading)
    page = out.read_text()
    assert "`lasp experiment g.yaml` — 2026-12-20, 2 CPUs, commit `abcdef0123`" in page
    assert "| shipped model (ODE, the shipped stage) | 0.123 |" in page
    assert "not run (not reached) (0.327)" in page  # the ablation rows, still to train
    records = tmp_path / "docs" / "results"
    assert (records / "paper_table3.png").read_bytes() == b"png"
    assert "![paper_table3](results/paper_table3.png)" in page
    kept = json.loads((records / "paper_table3.json").read_text())
    assert kept["plot"] == "paper_table3.png" and "compose" not in kept
    point = kept["points"][0]
    assert "run_dir" not in point and "notes" not in point
    assert "by_speed" not in point["summary"]["methods"]["trajectory"]
    assert page.rstrip().endswith("prose")
    # the page is the records' alone: rebuilt from them without the folder, it is the same
    (folder / "experiment.json").unlink()
    assert render(records, out, reading) == page
    with pytest.raises(PublishError, match="not an experiment"):
        publish([tmp_path / "nothing"], out)
