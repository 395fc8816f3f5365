"""The analysis-only oracle: detections moved by the true motion of the objects they match."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lasp.shared.boxes import Boxes
from lasp.shared.classes import CLASS_INDEX
from lasp.shared.compensation.oracle import LABEL, oracle_move
from lasp.shared.data.reader import Dataset
from lasp.shared.messages import Detections, Stream, Tick
from lasp.shared.metrics.detection import concat_boxes
from lasp.shared.scoring.deadlines import latest_detections
from lasp.shared.scoring.records import RunData
from lasp.shared.scoring.report import format_table, markdown
from lasp.shared.scoring.score import score_run

W0 = 1_800_000_000_000_000
SIZE = [2.0, 4.5, 1.6]  # a car's w, l, h


def boxes(xy: list[tuple[float, float]], label: str = "car", yaw: float = 0.0,
          v: tuple[float, float] = (0.0, 0.0), score: float = 0.9) -> Boxes:
    n = len(xy)
    return Boxes(
        center=np.c_[np.asarray(xy, float).reshape(n, 2), np.full(n, 1.0)],
        size=np.tile(SIZE, (n, 1)), yaw=np.full(n, yaw),
        velocity=np.tile(np.asarray(v, float), (n, 1)), label=np.full(n, CLASS_INDEX[label]),
        score=np.full(n, score), attribute=np.full(n, -1),
    )


def _world() -> tuple[tuple[Boxes, np.ndarray], tuple[Boxes, np.ndarray]]:
    """Two cars (instances 7 and 9) at t0; at t_q car 7 has driven 3 m, turned 0.2 rad,
    and car 9 is gone while a new car 11 appeared."""
    t0 = Boxes(
        center=np.array([[10.0, 0.0, 1.0], [30.0, 5.0, 1.0]]), size=np.tile(SIZE, (2, 1)),
        yaw=np.array([0.1, 1.0]), velocity=np.array([[10.0, 0.0], [0.0, 0.0]]),
        label=np.full(2, CLASS_INDEX["car"]), score=np.ones(2), attribute=np.full(2, -1),
    )
    tq = Boxes(
        center=np.array([[50.0, 50.0, 1.0], [13.0, 0.5, 1.2]]), size=np.tile(SIZE, (2, 1)),
        yaw=np.array([0.0, 0.3]), velocity=np.array([[0.0, 0.0], [9.0, 2.0]]),
        label=np.full(2, CLASS_INDEX["car"]), score=np.ones(2), attribute=np.full(2, -1),
    )
    return (t0, np.array([7, 9])), (tq, np.array([11, 7]))


def test_a_matched_box_lands_exactly_on_its_ground_truth_at_the_query_time() -> None:
    gt_from, gt_to = _world()
    perfect = gt_from[0].select(np.array([0]))  # car 7 exactly as it was at t0
    off = boxes([(10.3, 0.0)], yaw=0.1, v=(10.0, 0.0))  # the same car, 0.3 m ahead
    out = oracle_move(perfect, gt_from, gt_to)
    target = gt_to[0].select(np.array([1]))  # car 7 at t_q
    assert (out.matched, out.moved) == (1, 1)
    np.testing.assert_allclose(out.boxes.center, target.center, atol=1e-12)
    np.testing.assert_allclose(out.boxes.yaw, target.yaw, atol=1e-12)
    np.testing.assert_allclose(out.boxes.velocity, target.velocity, atol=1e-12)
    assert out.boxes.score[0] == 1.0 and out.boxes.traj is None
    np.testing.assert_array_equal(out.boxes.size, perfect.size)
    np.testing.assert_array_equal(out.boxes.label, perfect.label)
    # a detection 0.3 m off keeps its 0.3 m error: the oracle moves, it does not correct
    moved = oracle_move(off, gt_from, gt_to).boxes
    np.testing.assert_allclose(moved.center[0] - target.center[0], [0.3, 0.0, 0.0], atol=1e-12)


def test_unmatched_boxes_stay_where_they_are() -> None:
    gt_from, gt_to = _world()
    wrong_class = boxes([(10.0, 0.0)], "truck")
    too_far = boxes([(12.5, 0.0)])  # 2.5 m from car 7
    for det in (wrong_class, too_far):
        out = oracle_move(det, gt_from, gt_to)
        assert (out.matched, out.moved) == (0, 0)
        np.testing.assert_array_equal(out.boxes.center, det.center)
        np.testing.assert_array_equal(out.boxes.yaw, det.yaw)
        np.testing.assert_array_equal(out.boxes.velocity, det.velocity)
    # two detections of one car: the higher score takes it, the other stays
    two = concat_boxes([boxes([(11.0, 0.0)], score=0.5), boxes([(10.0, 0.5)], score=0.9)])
    pair = oracle_move(two, gt_from, gt_to)
    assert (pair.matched, pair.moved) == (1, 1)
    np.testing.assert_allclose(pair.boxes.center, [[11.0, 0.0, 1.0], [13.0, 1.0, 1.2]])
    assert len(oracle_move(Boxes.empty(), gt_from, gt_to).boxes) == 0


def test_a_box_whose_object_is_gone_at_the_query_time_stays() -> None:
    gt_from, gt_to = _world()
    det = boxes([(30.2, 5.0)], yaw=1.0)  # car 9, absent at t_q
    out = oracle_move(det, gt_from, gt_to)
    assert (out.matched, out.moved) == (1, 0)
    np.testing.assert_array_equal(out.boxes.center, det.center)
    np.testing.assert_array_equal(out.boxes.yaw, det.yaw)
    nothing = oracle_move(det, gt_from, (Boxes.empty(), np.zeros(0, np.int64)))
    assert (nothing.matched, nothing.moved) == (1, 0)
    np.testing.assert_array_equal(nothing.boxes.center, det.center)


def _det(scene: str, index: int, t0: int, wall: int, boxes: Boxes, done_us: int,
         worker: str = "w", w_start_us: int = 2) -> Detections:
    return Detections(worker=worker, seq=index, detector="perfect", scene=scene, index=index,
                      t0=t0, w_frame=wall, w_recv=wall + 1, w_start=wall + w_start_us,
                      w_end=wall + done_us, boxes=boxes)


def _delayed_run(ds: Dataset, delay_us: int = 250_000) -> RunData:
    """A perfect detector on every sweep of scene 0 whose results reach the scorer
    `delay_us` after their frame, and a zero-hold compensator answering each tick on time
    with the newest result that had arrived."""
    scene = ds.scenes[0]
    t_first = scene.frames[0].timestamp
    run = RunData(meta={"run": "oracle", "clock_offset_us": 0})
    dets = []
    for f in scene.frames:
        wall = W0 + f.timestamp - t_first
        tick = Tick(scene=scene.token, index=f.index, t=f.timestamp, wall=wall)
        run.ticks.append((tick.wall, tick))
        truth = ds.ground_truth(f)
        d = _det(scene.token, f.index, f.timestamp, tick.wall,
                 truth.boxes.select(truth.num_pts != 0), delay_us - 100)
        run.detections.append((tick.wall + delay_us, d))
        dets.append((tick.wall + delay_us, d))
        held = [x for recv, x in dets if recv <= tick.wall]
        src = held[-1] if held else None
        run.streams["zero-hold"].append((tick.wall + 1_000, Stream(
            method="zero-hold", scene=tick.scene, index=tick.index, t=tick.t,
            wall=tick.wall + 1_000, boxes=src.boxes if src else Boxes.empty(),
            **({"t0": src.t0, "seq": src.seq, "worker": "w"} if src else {}))))
    return run


def test_the_oracle_row_bounds_what_compensation_can_win_back(synth_root: Path) -> None:
    ds = Dataset(synth_root)
    report = score_run(_delayed_run(ds), ds, grace_ms=50)
    zh, oracle = report.methods["zero-hold"], report.methods["oracle"]
    assert oracle["analysis_only"] is True and oracle["label"] == LABEL
    assert oracle["worker"] == "w" and oracle["boxes_moved"] > 0
    assert oracle["boxes_moved"] <= oracle["boxes_matched"] <= oracle["boxes"]
    # on moving traffic, held boxes trail their objects; moved ones sit on them
    assert oracle["online"]["mAP"] > zh["online"]["mAP"]
    assert oracle["online"]["mATE"] < 1e-9 < zh["online"]["mATE"]
    assert oracle["offline"] == report.offline["w"] and oracle["without_detection"] == 3
    assert oracle["detection_age_ms"]["p50"] == pytest.approx(zh["detection_age_ms"]["p50"])
    # no process: nothing failed, nothing marked, nothing asked of it in the outcome
    assert oracle["late"] == oracle["missing"] == oracle["unanswered"] == oracle["stale"] == 0
    assert "marked" not in oracle and "marked" in zh  # zero-hold sent no end of stream
    assert not any("oracle" in r for r in report.outcome["reasons"])
    # moving objects are where compensation matters: held boxes trail them, moved ones don't
    still_zh, still_or = zh["by_speed"]["bins"]["0-1 m/s"], oracle["by_speed"]["bins"]["0-1 m/s"]
    assert still_zh["pairs"] == still_or["pairs"] > 0 and still_zh["median_m"] < 0.05
    fast_zh, fast_or = zh["by_speed"]["bins"]["3-8 m/s"], oracle["by_speed"]["bins"]["3-8 m/s"]
    assert fast_or["pairs"] >= fast_zh["pairs"] > 0
    assert fast_or["median_m"] < 1e-9 and fast_zh["median_m"] > 0.5
    table = format_table(report)
    rows = [line for line in table.splitlines() if line.startswith("| ")][1:]
    assert rows[-1].startswith(f"| {LABEL} |") and rows[0].startswith("| zero-hold")
    md = markdown(report)
    assert "## Online error by ground-truth speed" in md and f"| {LABEL} | " in md
    assert "time dilation: none" in md


def test_each_worker_gets_its_own_oracle(synth_root: Path) -> None:
    ds = Dataset(synth_root)
    run = _delayed_run(ds)
    run.detections += [(recv, _det(d.scene, d.index, d.t0, d.w_frame, d.boxes, 1_000, "w2"))
                       for recv, d in list(run.detections)]
    report = score_run(run, ds, grace_ms=50)
    assert {"oracle/w", "oracle/w2"} <= set(report.methods) and "oracle" not in report.methods
    assert report.methods["oracle/w2"]["label"] == "oracle/w2 (ground truth; analysis only)"
    assert report.methods["oracle/w2"]["online"]["mAP"] >= report.methods["oracle/w"][
        "online"]["mAP"] - 1e-9


def test_the_oracle_uses_only_detections_that_had_arrived_by_the_deadline() -> None:
    ticks = [Tick(scene="s", index=i, t=i * 100_000, wall=W0 + i * 100_000) for i in range(3)]
    b = Boxes.empty()
    dets = [  # frame 0 arrives after tick 1's deadline, frame 1 in time for tick 1
        (W0 + 160_000, _det("s", 0, 0, W0, b, 1_000)),
        (W0 + 120_000, _det("s", 1, 100_000, W0 + 100_000, b, 1_000)),
    ]
    got = latest_detections(ticks, dets, 0, grace_us=50_000)
    assert [d.t0 if d else None for d in got] == [None, 100_000, 100_000]


def test_time_dilation_is_stated_and_latency_given_in_data_time(synth_root: Path) -> None:
    """Played at rate 0.5: 200 ms of wall processing is 100 ms of data time."""
    ds = Dataset(synth_root)
    scene = ds.scenes[0]
    t_first = scene.frames[0].timestamp
    run = RunData(meta={"run": "slow", "clock_offset_us": 0})
    for f in scene.frames:
        wall = W0 + 2 * (f.timestamp - t_first)  # rate 0.5: wall runs twice as fast
        tick = Tick(scene=scene.token, index=f.index, t=f.timestamp, wall=wall)
        run.ticks.append((wall, tick))
        truth = ds.ground_truth(f)
        run.detections.append((wall + 300_000, _det(
            scene.token, f.index, f.timestamp, wall, truth.boxes, 200_002)))
    report = score_run(run, ds)
    d = report.to_dict()
    assert d["rate"] == 0.5 and d["time_dilation"] == 2.0 and "rate_by_scene" not in d
    w = d["workers"]["w"]
    assert w["processing_ms"]["p50"] == pytest.approx(200.0)
    assert w["processing_data_ms"]["p50"] == pytest.approx(100.0)
    assert w["end_to_end_data_ms"]["p50"] == pytest.approx(150.0)
    assert w["worker_latency_data_ms"]["p50"] == pytest.approx(100.0005)
    assert w["fps_data"] == pytest.approx(w["fps"] / 0.5)
    md = markdown(d)
    assert ("time dilation: played at rate 0.5 (data time runs 2x slower than wall time); "
            "latencies below are in data time = wall x rate") in md
    table = format_table(d)
    assert "latency p50 (ms, data time)" in table and "| 100.0 |" in table
    # at rate 1 the data-time figures are the wall ones
    fast = score_run(_delayed_run(ds), ds).to_dict()
    assert fast["rate"] == 1.0 and fast["time_dilation"] == 1.0
    fw = fast["workers"]["w"]
    assert fw["processing_data_ms"] == fw["processing_ms"]
    assert fw["end_to_end_data_ms"] == fw["end_to_end_ms"] and fw["fps_data"] == fw["fps"]
