"""`lasp view`: the Rerun recording and the BEV video of a run, from a run log written by hand.

The log holds ticks and two methods' answers for every sweep of a small generated world,
with one answer of zero-hold arriving after its deadline, so the tests see the scorer's
deadline rule in what is shown (a stale, older answer at that query).
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers.world import make_world

from lasp.cli import main
from lasp.shared import messages as m
from lasp.shared.boxes import Boxes
from lasp.shared.classes import CAMERAS
from lasp.shared.data.frames import Frame
from lasp.shared.data.reader import Dataset
from lasp.shared.scoring.runlog import RunLogWriter
from lasp.view.bev import BevLayout
from lasp.view.scored import query_states
from lasp.view.source import open_run

rr_chunk = pytest.importorskip("rerun.chunk")

RUN = "view-test"
PERIOD_US = 83_333
W0 = 1_800_000_000_000_000
GRACE_MS = 50.0
HOLD = 3  # zero-hold's answer at sweep i comes from the detection of sweep i - HOLD
LATE = 5  # zero-hold's answer for this sweep arrives after the deadline
METHODS = ["trajectory", "zero-hold"]


def entity_paths(methods: list[str], cameras: tuple[str, ...]) -> list[str]:
    """Every entity path the recording must log to (docs/view.md lists them)."""
    paths = ["world", "world/ego", "world/gt", *(f"world/{name}" for name in methods)]
    paths += [f"cameras/{c}" for c in cameras]
    paths += ["metrics/gt/boxes"]
    for name in methods:
        paths += [f"metrics/{name}/{k}" for k in ("age_ms", "boxes", "matched", "latency_ms")]
    return paths


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 1-second scenes (12 sweeps each), small images."""
    return make_world(tmp_path_factory.mktemp("view-world"), duration=1.0, width=160,
                      height=90)


def _stream(method: str, f: Frame, src: Frame, seq: int, boxes: Boxes) -> m.Stream:
    return m.Stream(method=method, scene=f.scene_token, index=f.index, t=f.timestamp,
                    wall=W0, boxes=boxes, t0=src.timestamp, seq=seq, worker="detector-0")


def write_run(folder: Path, world: Path) -> Path:
    """A run log: every sweep of both scenes ticked; trajectory answers with the GT of the
    query time (none for each scene's first sweep), zero-hold with the GT HOLD sweeps back."""
    ds = Dataset(world)
    with RunLogWriter(folder / "run.log") as log:
        log.append_meta({"run": RUN, "dataroot": str(world), "grace_ms": GRACE_MS,
                         "clock_offset_us": 0})
        wall = W0
        for scene in ds.scenes:
            for i, f in enumerate(scene.frames):
                wall += PERIOD_US
                tick = m.Tick(scene=f.scene_token, index=f.index, t=f.timestamp, wall=wall)
                log.append(f"lasp/{RUN}/ticks", m.encode(tick), wall + 1_000)
                held = scene.frames[max(i - HOLD, 0)]
                late = int((GRACE_MS + 30) * 1000) if i == LATE else 0
                zh = _stream("zero-hold", f, held, i, ds.ground_truth(held).boxes)
                log.append(f"lasp/{RUN}/stream/zero-hold", m.encode(zh), wall + 5_000 + late)
                if i:
                    tr = _stream("trajectory", f, held, i, ds.ground_truth(f).boxes)
                    log.append(f"lasp/{RUN}/stream/trajectory", m.encode(tr), wall + 7_000)
    (folder / "report.md").write_text("# Run view-test\n\nscores\n")
    return folder


@pytest.fixture(scope="module")
def run_dir(world: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_run(tmp_path_factory.mktemp("runs") / RUN, world)


def _sweeps(world: Path) -> list[int]:
    return [len(s.frames) for s in Dataset(world).scenes]


def test_shown_answers_follow_the_deadline_rule(run_dir: Path) -> None:
    src = open_run(run_dir)
    states = list(query_states(src, METHODS, src.scenes[0], min_score=0.0))
    first, late = states[0].answers, states[LATE].answers
    assert not first["trajectory"].answered and math.isnan(first["trajectory"].age_ms)
    # the late answer is not shown: the one before it is, stale, from an older detection
    zh = late["zero-hold"]
    t = [s.tick.t for s in states]
    assert zh.stale and zh.age_ms == pytest.approx((t[LATE] - t[LATE - 1 - HOLD]) / 1e3)
    assert zh.latency_ms == pytest.approx(5 + GRACE_MS + 30)
    # trajectory shows the GT of the query time: every scored GT box is matched
    on_time = states[LATE].answers["trajectory"]
    assert not on_time.stale and on_time.matched == len(states[LATE].gt) > 0


def test_recording_holds_every_query_and_entity(run_dir: Path, world: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    assert main(["view", str(run_dir)]) == 0
    rrd = run_dir / "run.rrd"
    assert capsys.readouterr().out.strip() == str(rrd)
    reader = rr_chunk.RrdReader(rrd)
    assert len(reader.recordings()) == 1 and reader.blueprints()
    paths = {p.lstrip("/") for p in reader.store().schema().entity_paths()}
    assert set(entity_paths(METHODS, CAMERAS)) <= paths
    rows: dict[str, int] = {}
    for chunk in reader.stream().to_chunks():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    n = sum(_sweeps(world))
    for path in ["/world/gt", "/world/ego", "/world/zero-hold", "/world/trajectory",
                 *(f"/cameras/{c}" for c in CAMERAS), "/metrics/zero-hold/age_ms"]:
        assert rows[path] == n, path
    assert rows["/metrics/trajectory/age_ms"] == n - 2  # no answer at each scene's first sweep
    assert "[run.rrd](run.rrd)" in (run_dir / "report.md").read_text()


def test_recording_of_one_scene_and_method(run_dir: Path, world: Path, tmp_path: Path) -> None:
    scene = Dataset(world).scenes[1]
    out = tmp_path / "one.rrd"
    assert main(["view", str(run_dir), "--scene", scene.name, "--method", "zero-hold",
                 "--out", str(out)]) == 0
    reader = rr_chunk.RrdReader(out)
    paths = {p.lstrip("/") for p in reader.store().schema().entity_paths()}
    assert "world/zero-hold" in paths and "world/trajectory" not in paths
    gt_rows = sum(c.num_rows for c in reader.stream().to_chunks() if c.entity_path == "/world/gt")
    assert gt_rows == len(scene.frames)


def test_bev_video_has_a_frame_per_query(run_dir: Path, world: Path,
                                         capsys: pytest.CaptureFixture) -> None:
    scene = Dataset(world).scenes[0]
    assert main(["view", str(run_dir), "--video"]) == 0
    video = run_dir / f"bev_{scene.name}.mp4"
    assert capsys.readouterr().out.strip() == str(video)
    cap = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    width, height = BevLayout(len(METHODS)).size
    assert len(frames) == len(scene.frames)
    assert frames[0].shape == (height, width, 3) == (430, 800, 3)
    assert np.mean(frames[-1]) > 20  # drawn on, not a black frame
    report = (run_dir / "report.md").read_text()
    assert report.count("## Look at the run") == 1 and f"[{video.name}]" in report


def _error(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    return err


def test_clear_errors(run_dir: Path, world: Path, tmp_path: Path,
                      capsys: pytest.CaptureFixture) -> None:
    assert "no run.log" in _error(["view", str(tmp_path)], capsys)
    assert "no such run folder" in _error(["view", str(tmp_path / "nope")], capsys)
    err = _error(["view", str(run_dir), "--method", "kalman"], capsys)
    assert "unknown method kalman" in err and "zero-hold" in err
    assert "not played" in _error(["view", str(run_dir), "--scene", "scene-x"], capsys)
    gone = tmp_path / "gone-world"
    shutil.copytree(world, gone)
    moved = write_run(tmp_path / "moved", gone)
    shutil.rmtree(gone)
    assert "is gone" in _error(["view", str(moved)], capsys)
    assert main(["view", str(moved), "--data", str(world), "--out", str(tmp_path / "x.rrd")]) == 0
