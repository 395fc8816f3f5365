"""`lasp experiment`: grid files, and a real two-point latency sweep through the bench."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from helpers.reports import compensator_rows
from helpers.world import fixed_profile, make_world

from lasp.experiment.grid import GridError, load_grid, points
from lasp.experiment.run import run_experiment
from lasp.launch.compose import ComposeError, derive_compose

REPO = Path(__file__).resolve().parents[1]


def _grid(path: Path, **doc) -> Path:
    path.write_text(yaml.safe_dump(doc))
    return path


def test_grid_axes_make_every_combination(tmp_path: Path) -> None:
    fixed_profile(tmp_path / "f50.json", 50.0)
    g = load_grid(
        _grid(
            tmp_path / "g.yaml",
            cpus=[1.0, 0.5],
            profiles=["orin", "f50.json"],
            net=["local", {"name": "slow", "rate_mbit": 4}],
            methods=["zero-hold"],
            vary={"LASP_RATE": ["1.0", "2.0"]},
        )
    )
    pts = points(g)
    assert len(pts) == 16
    assert len({p.label for p in pts}) == 16
    assert [p.id for p in pts[:2]] == ["p01", "p02"]
    # a profile file is found beside the grid and handed to the worker as an absolute path
    assert {p.profile_arg for p in pts} == {"orin", str(tmp_path / "f50.json")}
    slow = [p for p in pts if p.net.name == "slow"]
    assert slow and all(p.net.two_hosts and p.net.link.rate_mbit == 4 for p in slow)
    assert g.needs_hosts and not g.needs_netem
    assert load_grid(REPO / "deploy/experiments/latency_sweep.yaml").name == "latency_sweep"
    assert len(points(load_grid(REPO / "deploy/experiments/link_sweep.yaml"))) == 4


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"profiles": ["orin"]}, "needs 'methods'"),
        ({"methods": ["zero-hold"], "profiles": ["no-such-platform"]}, "no such latency profile"),
        ({"methods": ["zero-hold"], "cpus": ["lots"]}, "cpus must be numbers"),
        ({"methods": ["zero-hold"], "gpus": [1]}, "unknown keys ['gpus']"),
        ({"methods": ["zero-hold"], "net": [{"rate_mbit": -1}]}, "rate_mbit must be > 0"),
        ({"methods": ["zero-hold"], "env": {"LASP_PROFILE": "orin"}}, "set by the experiment"),
        ({"methods": ["zero-hold"], "plot_latency": "wall"}, "plot_latency is one of"),
    ],
)
def test_bad_grids_are_refused_with_the_reason(tmp_path: Path, doc: dict, message: str) -> None:
    with pytest.raises(GridError) as err:
        load_grid(_grid(tmp_path / "g.yaml", **doc))
    assert message in str(err.value)


def test_link_shapes_become_tc_commands() -> None:
    from lasp.launch.netns import LinkShape

    assert LinkShape().tc_commands("v") == []  # the bare veth
    assert LinkShape(rate_mbit=8).tc_commands("v") == [
        ["tc", "qdisc", "add", "dev", "v", "root", "tbf", "rate", "8mbit", "burst", "32kbit",
         "latency", "400ms"]
    ]  # fmt: skip
    assert LinkShape(delay_ms=20).tc_commands("v") == [
        ["tc", "qdisc", "add", "dev", "v", "root", "netem", "delay", "20ms"]
    ]
    both = LinkShape(rate_mbit=4, delay_ms=20).tc_commands("v")
    assert [c[5:7] for c in both] == [["root", "handle"], ["parent", "1:1"]]
    assert "netem" in both[0] and "tbf" in both[1]
    with pytest.raises(ValueError, match="rate_mbit"):
        LinkShape(rate_mbit=0)


def test_methods_choose_the_compensators_started(tmp_path: Path) -> None:
    doc, detectors = derive_compose(["zero-hold", "kalman"])
    names = set(doc["services"])
    assert "compensator-zero-hold" in names and "compensator-kalman" in names
    assert "compensator-constant-velocity" not in names
    assert detectors == ["detector"]
    wait = doc["services"]["replayer"]["command"]
    waited = wait[wait.index("--wait-for") + 1].split(",")
    assert "compensator-kalman" in waited and "compensator-trajectory" not in waited
    with pytest.raises(ComposeError, match="no compensator"):
        derive_compose(["zero-hold", "clairvoyant"])
    # the experiment refuses such a grid as a grid error, before any point runs
    grid = load_grid(_grid(tmp_path / "g.yaml", methods=["zero-hold", "clairvoyant"]))
    with pytest.raises(GridError, match="no compensator"):
        run_experiment(grid, tmp_path / "world", tmp_path / "out", progress=lambda _: None)
    assert not (tmp_path / "out" / "runs").exists()


@pytest.mark.slow
def test_latency_sweep_two_points_table_plots_and_a_failed_point(tmp_path: Path) -> None:
    world = make_world(
        tmp_path / "world", scenes=2, duration=6.0, width=160, height=90, split_val=0.5
    )
    fixed_profile(tmp_path / "fast.json", 100.0)
    fixed_profile(tmp_path / "slow.json", 400.0)
    grid = _grid(
        tmp_path / "sweep.yaml",
        name="sweep",
        profiles=["fast.json", "slow.json"],
        methods=["zero-hold", "constant-velocity"],
        env={"LASP_DETECTOR": "replay"},
        timeout_s=150,
    )
    out = tmp_path / "out"
    res = subprocess.run(
        [sys.executable, "-m", "lasp.cli", "experiment", "--grid", str(grid),
         "--data", str(world), "--out", str(out)],
        capture_output=True, text=True, timeout=400, cwd=REPO,
    )  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    assert "[1/2] p01" in res.stderr and "[2/2] p02" in res.stderr  # progress per point
    exp = json.loads((out / "experiment.json").read_text())
    fast, slow = exp["points"]
    assert fast["status"] == slow["status"] == "ok"
    assert fast["run"] != slow["run"]
    assert (Path(fast["run_dir"]) / "report.json").is_file()
    f, s = fast["summary"], slow["summary"]
    # the achieved latency follows the profile, and a slower detector answers fewer frames
    assert f["processing_ms_p50"] == pytest.approx(100.0, abs=20.0)
    assert s["processing_ms_p50"] == pytest.approx(400.0, abs=20.0)
    assert s["fps"] < f["fps"]
    # held boxes go stale: the longer latency scores lower online, the same offline
    zf, zs = f["methods"]["zero-hold"], s["methods"]["zero-hold"]
    assert zs["online_mAP"] < zf["online_mAP"]
    assert zs["ratio"] < zf["ratio"]
    assert set(compensator_rows(f["methods"])) == {"zero-hold", "constant-velocity"}
    assert f["methods"]["oracle"]["analysis_only"]
    md = (out / "experiment.md").read_text()
    rows = [line for line in md.splitlines() if line.startswith("| p0")]
    assert [r.split("|")[1].strip() for r in rows] == ["p01", "p02"]
    assert "slow.json" in rows[1] and "zero-hold: online mAP" in md
    for name in ("experiment.png", "score_vs_fps.png", "ratio.png"):
        assert (out / name).stat().st_size > 5000, name

    # a point that cannot run is recorded as failed, with its reason and its logs
    bad = _grid(
        tmp_path / "bad.yaml",
        name="bad",
        profiles=["fast.json"],
        methods=["zero-hold"],
        env={"LASP_SPLIT": "no-such-split", "LASP_DETECTOR": "replay"},
        timeout_s=150,
    )
    res = subprocess.run(
        [sys.executable, "-m", "lasp.cli", "experiment", "--grid", str(bad),
         "--data", str(world), "--out", str(tmp_path / "bad")],
        capture_output=True, text=True, timeout=200, cwd=REPO,
    )  # fmt: skip
    assert res.returncode == 1, res.stdout + res.stderr
    (p,) = json.loads((tmp_path / "bad" / "experiment.json").read_text())["points"]
    assert p["status"] == "failed"
    assert "replayer exited" in p["error"] and "no-such-split" in p["error"]
    assert (Path(p["logs"]) / "replayer.log").is_file()
    assert "failed" in (tmp_path / "bad" / "experiment.md").read_text()
