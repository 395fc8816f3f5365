"""Detection / trajectory metrics on hand-computed cases, results files, and the CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.metrics_cases import random_case

from lasp.shared.boxes import Boxes
from lasp.shared.classes import ATTRIBUTE_INDEX, CLASS_INDEX, DETECTION_CLASSES
from lasp.shared.metrics import (
    DetectionConfig,
    TooManyBoxesError,
    cap_boxes_per_sample,
    devkit_rank,
    evaluate_detection,
    filter_bike_racks,
    filter_by_range,
    greedy_match,
)
from lasp.shared.metrics.results_io import (
    ResultsFormatError,
    load_results,
    parse_results,
    results_document,
    write_results,
)
from lasp.shared.metrics.trajectory import (
    evaluate_trajectories,
    match_boxes,
    trajectory_errors,
)

CAR = DetectionConfig(class_names=("car",))
MOVING = ATTRIBUTE_INDEX["vehicle.moving"]


def boxes(xy, label="car", score=None, yaw=None, size=None, vel=None, attr=None) -> Boxes:
    """Small Boxes from lists; defaults: a 2x4x1.5 box, yaw 0, still, attribute of the class."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    n = len(xy)
    labels = np.full(n, CLASS_INDEX[label]) if isinstance(label, str) else np.asarray(
        [CLASS_INDEX[c] for c in label])
    default_attr = np.array([MOVING if DETECTION_CLASSES[c] == "car" else -1 for c in labels])
    return Boxes(
        center=np.c_[xy, np.zeros(n)],
        size=np.tile([2.0, 4.0, 1.5], (n, 1)) if size is None else np.asarray(size, float),
        yaw=np.zeros(n) if yaw is None else np.asarray(yaw, float),
        velocity=np.zeros((n, 2)) if vel is None else np.asarray(vel, float),
        label=labels.astype(np.int64),
        score=np.ones(n) if score is None else np.asarray(score, float),
        attribute=default_attr if attr is None else np.asarray(attr, np.int64),
    )


def ap_of(precision_at_full_recall: float) -> float:
    """AP when precision is 1 below full recall and `p` at recall 1 (two-step curves)."""
    prec = np.ones(101)
    prec[100] = precision_at_full_recall
    return float(np.mean(np.clip(prec[11:] - 0.1, 0, None))) / 0.9


# --------------------------------------------------------------------- detection


def test_perfect_predictions_score_one_everywhere():
    rng = np.random.default_rng(0)
    gt = []
    for _ in range(4):
        labels = [*DETECTION_CLASSES, *rng.choice(DETECTION_CLASSES, 6)]
        attrs = [{"car": MOVING, "pedestrian": ATTRIBUTE_INDEX["pedestrian.moving"]}.get(c, -1)
                 for c in labels]
        attrs = [ATTRIBUTE_INDEX["cycle.with_rider"] if c in ("bicycle", "motorcycle")
                 else ATTRIBUTE_INDEX["vehicle.parked"] if a == -1 and c in
                 ("truck", "bus", "trailer", "construction_vehicle") else a
                 for c, a in zip(labels, attrs, strict=True)]
        gt.append(boxes(rng.uniform(-30, 30, (len(labels), 2)), labels,
                        score=rng.uniform(0.1, 1, len(labels)), yaw=rng.uniform(-3, 3, len(labels)),
                        vel=rng.normal(0, 2, (len(labels), 2)), attr=attrs))
    m = evaluate_detection(gt, gt)
    assert m.mAP == pytest.approx(1.0)
    for name in ("mATE", "mASE", "mAOE", "mAVE", "mAAE"):
        assert m.summary()[name] == pytest.approx(0.0, abs=1e-12)
    assert pytest.approx(1.0) == m.NDS
    assert math.isnan(m.label_tp_errors["traffic_cone"]["orient_err"])


def test_one_shifted_box():
    gt = [boxes([[10.0, 5.0]])]
    pred = [boxes([[11.5, 5.0]], score=[0.9])]
    m = evaluate_detection(gt, pred, CAR)
    assert m.label_aps["car"] == pytest.approx({0.5: 0.0, 1.0: 0.0, 2.0: 1.0, 4.0: 1.0})
    assert m.mAP == pytest.approx(0.5)
    assert m.label_tp_errors["car"]["trans_err"] == pytest.approx(1.5)
    # NDS: 5 * 0.5 + max(0, 1 - 1.5) + 4 perfect TP scores, over 10.
    assert pytest.approx((2.5 + 0 + 4) / 10) == m.NDS


def test_higher_score_is_matched_first():
    gt = [boxes([[0.0, 0.0]])]
    pred = [boxes([[0.1, 0.0], [0.0, 0.0]], score=[0.9, 0.5])]
    m = evaluate_detection(gt, pred, CAR)
    assert m.label_tp_errors["car"]["trans_err"] == pytest.approx(0.1)  # not the closer one
    assert m.label_aps["car"][0.5] == pytest.approx(ap_of(0.5))


def test_equal_scores_later_box_first_like_the_devkit():
    gt = [boxes([[0.0, 0.0]])]
    a = evaluate_detection(gt, [boxes([[0.1, 0.0], [0.0, 0.0]], score=[0.5, 0.5])], CAR)
    b = evaluate_detection(gt, [boxes([[0.0, 0.0], [0.1, 0.0]], score=[0.5, 0.5])], CAR)
    assert a.label_tp_errors["car"]["trans_err"] == pytest.approx(0.0)
    assert b.label_tp_errors["car"]["trans_err"] == pytest.approx(0.1)


def test_tie_across_samples_follows_prediction_sample_order():
    gt = [boxes([[0.0, 0.0]]), boxes([[0.0, 0.0], [9.0, 9.0]])]
    pred = [boxes([[0.0, 0.0]], score=[0.5]), boxes([[50.0, 0.0]], score=[0.5])]
    # Sample order 0, 1: the FP of sample 1 comes first -> precision 0 then 0.5.
    first = evaluate_detection(gt, pred, CAR)
    second = evaluate_detection(gt, pred, CAR, pred_sample_order=[1, 0])
    assert first.label_aps["car"][2.0] < second.label_aps["car"][2.0]


def test_closest_untaken_gt_and_strict_threshold():
    gt = [boxes([[0.0, 0.0], [1.0, 0.0]])]
    pred = [boxes([[0.9, 0.0], [0.2, 0.0]], score=[0.9, 0.8])]
    m = evaluate_detection(gt, pred, CAR)
    # First pred takes GT 1 (0.1 m), second the remaining GT 0 (0.2 m): cumulative means.
    curve = m.curves[("car", 2.0)].errors["trans_err"]
    assert curve[50] == pytest.approx(0.1) and curve[100] == pytest.approx(0.15)
    exact = evaluate_detection([boxes([[0.0, 0.0]])], [boxes([[0.5, 0.0]])], CAR)
    assert exact.label_aps["car"][0.5] == 0.0  # distance == threshold is no match
    assert exact.label_aps["car"][1.0] == pytest.approx(1.0)


def test_class_without_gt_scores_zero_and_one():
    cfg = DetectionConfig(class_names=("car", "truck"))
    gt = [boxes([[0.0, 0.0]])]
    pred = [boxes([[0.0, 0.0], [5.0, 5.0]], label=["car", "truck"])]
    m = evaluate_detection(gt, pred, cfg)
    assert m.mean_dist_aps["truck"] == 0.0
    assert all(v == 1.0 for v in m.label_tp_errors["truck"].values())
    assert m.mAP == pytest.approx(0.5)
    assert m.tp_errors["trans_err"] == pytest.approx(0.5)  # mean of car 0 and truck 1


def test_no_match_at_all_gives_no_prediction_curves():
    m = evaluate_detection([boxes([[0.0, 0.0]])], [boxes([[30.0, 0.0]])], CAR)
    assert m.mAP == 0.0
    assert m.tp_errors["trans_err"] == 1.0
    assert m.NDS == 0.0


def test_barrier_orientation_has_half_period_and_cone_has_none():
    cfg = DetectionConfig(class_names=("car", "barrier", "traffic_cone"))
    gt = [boxes([[0, 0], [10, 0], [20, 0]], ["car", "barrier", "traffic_cone"])]
    pred = [boxes([[0, 0], [10, 0], [20, 0]], ["car", "barrier", "traffic_cone"],
                  yaw=[np.pi, np.pi, np.pi], vel=[[1, 0], [1, 0], [1, 0]])]
    m = evaluate_detection(gt, pred, cfg)
    tp = m.label_tp_errors
    assert tp["car"]["orient_err"] == pytest.approx(np.pi)
    assert tp["barrier"]["orient_err"] == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(tp["traffic_cone"]["orient_err"])
    assert math.isnan(tp["traffic_cone"]["vel_err"]) and math.isnan(tp["barrier"]["vel_err"])
    assert math.isnan(tp["traffic_cone"]["attr_err"]) and math.isnan(tp["barrier"]["attr_err"])
    assert not math.isnan(tp["traffic_cone"]["scale_err"])
    assert m.tp_errors["orient_err"] == pytest.approx(np.pi / 2)  # NaN cone skipped
    assert m.tp_errors["vel_err"] == pytest.approx(1.0)  # car only


def test_gt_without_attribute_scores_attr_error_one():
    gt = [boxes([[0.0, 0.0]], attr=[-1])]
    m = evaluate_detection(gt, gt, CAR)
    assert m.label_tp_errors["car"]["attr_err"] == 1.0  # all-NaN attribute errors -> 1


def test_cap_of_500_boxes():
    many = boxes(np.c_[np.arange(501.0), np.zeros(501)], score=np.linspace(0, 1, 501))
    with pytest.raises(TooManyBoxesError, match="501"):
        evaluate_detection([boxes([[0.0, 0.0]])], [many], CAR)
    (cut,) = cap_boxes_per_sample([many], 500, "truncate")
    assert len(cut) == 500 and cut.score.min() == pytest.approx(1 / 500)
    m = evaluate_detection([boxes([[500.0, 0.0]])], [many], CAR, on_excess="truncate")
    # The kept top box is the match; the 499 others are FPs after it.
    assert m.label_aps["car"][0.5] == pytest.approx(ap_of(1 / 500))


def test_range_and_point_filters():
    ego = np.array([[100.0, 0.0]])
    b = boxes([[149.0, 0.0], [150.0, 0.0], [140.0, 0.0]], ["car", "car", "pedestrian"])
    kept = filter_by_range(b, ego[0])
    assert kept.center[:, 0].tolist() == [149.0]  # strictly within 50 m; pedestrian 40 m
    gt = [boxes([[100.0, 0.0], [120.0, 0.0]])]
    pred = [boxes([[100.0, 0.0], [120.0, 0.0], [170.0, 0.0]], score=[0.9, 0.5, 0.95])]
    assert evaluate_detection(gt, pred, CAR, ego_xy=ego).mAP == pytest.approx(1.0)
    unfiltered = evaluate_detection(gt, pred, CAR)
    assert unfiltered.mAP < 1.0  # the far box is a high-scoring FP
    no_pts = evaluate_detection(gt, pred, CAR, ego_xy=ego, gt_num_pts=[np.array([5, 0])])
    assert no_pts.label_aps["car"][0.5] == pytest.approx(ap_of(0.5))


def test_bike_rack_filter():
    rack = boxes([[10.0, 0.0]], size=[[4.0, 2.0, 2.0]], label="barrier")
    cycles = boxes([[10.5, 1.5], [13.0, 0.0], [10.0, 0.0]], ["bicycle", "bicycle", "car"])
    kept = filter_bike_racks(cycles, rack)
    assert kept.center[:, 0].tolist() == [13.0, 10.0]


def reference_match(gt_xy, gt_group, pred_xy, pred_group, score, th):
    """The devkit's loop, literally, as the oracle for the vectorised matcher."""
    order = [i for (_, i) in sorted((v, i) for i, v in enumerate(score))][::-1]
    taken, out = set(), np.full(len(pred_xy), -1)
    for p in order:
        best, best_d = None, np.inf
        for g in range(len(gt_xy)):
            if gt_group[g] == pred_group[p] and g not in taken:
                d = np.linalg.norm(pred_xy[p] - gt_xy[g])
                if d < best_d:
                    best, best_d = g, d
        if best_d < th:
            taken.add(best)
            out[p] = best
    return out


@pytest.mark.parametrize("seed", range(6))
def test_matcher_equals_sequential_greedy(seed):
    rng = np.random.default_rng(seed)
    n_g, n_p = rng.integers(5, 60), rng.integers(5, 90)
    gt_xy = rng.uniform(0, 8, (n_g, 2))
    gt_group = rng.integers(0, 3, n_g)
    half = n_p // 2
    near = gt_xy[rng.integers(0, n_g, half)] + rng.normal(0, 0.7, (half, 2))
    pred_xy = np.concatenate([near, rng.uniform(0, 8, (n_p - half, 2))])
    pred_group = rng.integers(0, 3, n_p)
    score = np.round(rng.random(n_p), 1)  # many ties
    ths = [0.5, 1.0, 2.0, 4.0]
    match, dist = greedy_match(gt_xy, gt_group, pred_xy, pred_group, devkit_rank(score), ths)
    for t, th in enumerate(ths):
        ref = reference_match(gt_xy, gt_group, pred_xy, pred_group, score, th)
        np.testing.assert_array_equal(match[t], ref)
        hit = ref >= 0
        expect = np.linalg.norm(pred_xy[hit] - gt_xy[ref[hit]], axis=1)
        np.testing.assert_allclose(dist[t, hit], expect)


def test_synthetic_case_runs_and_is_bounded():
    case = random_case(40, seed=3, quantise_scores=True)
    m = evaluate_detection(case.gt, case.pred, ego_xy=case.ego_xy, gt_num_pts=case.num_pts)
    assert 0 < m.mAP < 1 and 0 < m.NDS < 1
    d = json.loads(json.dumps(m.to_dict()))
    assert set(d["per_class_AP"]) == set(DETECTION_CLASSES)
    assert d["per_class_tp_errors"]["traffic_cone"]["orient_err"] is None


# -------------------------------------------------------------------- trajectory


def test_trajectory_errors_hand_computed():
    steps = np.arange(1, 7, dtype=float)
    gt = np.stack([steps, np.zeros(6)], -1)[None]  # (1, 6, 2)
    near = gt[0] + [0.0, 1.0]
    far = gt[0] + [0.0, 3.0]
    pred = np.stack([near, far])[None]  # (1, 2, 6, 2)
    ade, fde, miss, ok = trajectory_errors(pred, gt)
    assert (ade[0], fde[0], miss[0], ok[0]) == (pytest.approx(1.0), pytest.approx(1.0), False, True)
    ade, fde, miss, _ = trajectory_errors(pred, gt, prob=np.array([[0.2, 0.8]]), k=1)
    assert ade[0] == pytest.approx(3.0) and miss[0]
    # Last two steps missing: FDE at step 4; a drifting mode only differs there.
    drift = gt[0] + np.c_[np.zeros(6), [0, 0, 0, 1, 5, 9]]
    valid = np.array([[True] * 4 + [False] * 2])
    ade, fde, miss, _ = trajectory_errors(drift[None, None], gt, valid)
    assert ade[0] == pytest.approx(0.25) and fde[0] == pytest.approx(1.0) and not miss[0]
    _, _, _, ok = trajectory_errors(drift[None, None], gt, np.zeros((1, 6), bool))
    assert not ok[0]


def with_traj(b: Boxes, traj: np.ndarray, times: np.ndarray, prob=None) -> Boxes:
    from dataclasses import replace

    m = traj.shape[1]
    prob = np.full((len(b), m), 1 / m) if prob is None else prob
    return replace(b, traj=traj, traj_prob=prob, traj_times=times)


def test_evaluate_trajectories_on_matched_boxes():
    times = np.array([0.5, 1.0, 1.5, 2.0])
    gt_b = boxes([[0.0, 0.0], [20.0, 0.0]])
    fut = np.stack([np.c_[times * 10, np.zeros(4)], np.c_[20 + times * 0, times * 5]])[:, None]
    gt = [with_traj(gt_b, fut, times)]
    # Pred 0 matches GT 0 and is 1 m off laterally; pred 1 is a FP far away; GT 1 is missed.
    pred_b = boxes([[0.3, 0.0], [50.0, 0.0]], score=[0.9, 0.8])
    ptraj = np.stack([fut[0, 0] + [0.0, 1.0], fut[1, 0]])[:, None]
    fine_times = np.array([0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0])
    fine = np.stack([
        np.stack([np.interp(fine_times, times, ptraj[i, 0, :, j]) for j in range(2)], -1)
        for i in range(2)
    ])[:, None]
    pred = [with_traj(pred_b, fine, fine_times)]  # resampled onto the GT step times
    sample, gi, pi = match_boxes(gt, pred)
    assert (sample.tolist(), gi.tolist(), pi.tolist()) == ([0], [0], [0])
    tm = evaluate_trajectories(gt, pred)
    assert tm.count == 1 and tm.min_ade == pytest.approx(1.0) and tm.miss_rate == 0.0
    assert json.loads(json.dumps(tm.to_dict()))["minFDE"] == pytest.approx(1.0)


# ------------------------------------------------------------------ results file


def test_results_roundtrip(tmp_path: Path):
    case = random_case(5, seed=1)
    gt_path, pred_path = tmp_path / "gt.json", tmp_path / "pred.json"
    write_results(gt_path, case.tokens, case.gt, num_pts=case.num_pts, with_score=False)
    write_results(pred_path, case.tokens, case.pred)
    gt = load_results(gt_path, require_score=False)
    pred = load_results(pred_path)
    assert gt.tokens == case.tokens and (gt.boxes[0].score == 1.0).all()
    np.testing.assert_array_equal(gt.num_pts[2], case.num_pts[2])
    for a, b in zip(pred.boxes, case.pred, strict=True):
        np.testing.assert_allclose(a.center, b.center)
        np.testing.assert_allclose(np.cos(a.yaw - b.yaw), 1.0)
        np.testing.assert_array_equal(a.label, b.label)
        np.testing.assert_array_equal(a.attribute, b.attribute)


def good_box(**over) -> dict:
    box = {"sample_token": "s1", "translation": [1, 2, 0], "size": [2, 4, 1.5],
           "rotation": [1, 0, 0, 0], "velocity": [0, 0], "detection_name": "car",
           "detection_score": 0.5, "attribute_name": "vehicle.moving"}
    box.update(over)
    return {k: v for k, v in box.items() if v is not None}


@pytest.mark.parametrize(
    ("box", "needle"),
    [
        (good_box(rotation=None), "missing key(s) ['rotation']"),
        (good_box(detection_name="tank"), "unknown detection_name 'tank'"),
        (good_box(translation=[1, 2]), "'translation' must be a list of 3 numbers"),
        (good_box(size=[2, "4", 1]), "'size' must be a list of 3 numbers"),
        (good_box(size=[2, 0, 1]), "'size' must be positive"),
        (good_box(detection_score=None), "missing key(s) ['detection_score']"),
        (good_box(detection_score=float("nan")), "'detection_score' must be a finite"),
        (good_box(attribute_name="vehicle.flying"), "unknown attribute_name"),
        (good_box(sample_token="other"), "differs from its key"),
        (good_box(num_pts=2.5), "'num_pts' must be an integer"),
        ("car", "must be an object"),
    ],
)
def test_results_errors_name_file_sample_and_box(box, needle):
    doc = {"results": {"s0": [good_box(sample_token="s0")], "s1": [good_box(), box]}}
    with pytest.raises(ResultsFormatError) as err:
        parse_results(doc, "f.json")
    msg = str(err.value)
    assert msg.startswith("f.json: sample 's1', box 1: ") and needle in msg


def test_results_file_level_errors(tmp_path: Path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ResultsFormatError, match=r"bad\.json: not valid JSON"):
        load_results(bad)
    with pytest.raises(ResultsFormatError, match="no top-level 'results'"):
        parse_results({"meta": {}}, "x.json")
    with pytest.raises(ResultsFormatError, match="sample 's': expected a list"):
        parse_results({"results": {"s": {}}}, "x.json")
    with pytest.raises(ResultsFormatError, match="cannot read"):
        load_results(tmp_path / "missing.json")
    gt = parse_results({"results": {"s": [good_box(detection_score=None, sample_token="s")]}},
                       require_score=False)
    assert gt.boxes[0].score.tolist() == [1.0]


# ---------------------------------------------------------------------------- CLI


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lasp.cli", "metrics", *args],
                          capture_output=True, text=True, timeout=120)


def test_cli_end_to_end(tmp_path: Path):
    case = random_case(30, seed=5)
    gt_p, pred_p, out_p = tmp_path / "gt.json", tmp_path / "pred.json", tmp_path / "m.json"
    write_results(gt_p, case.tokens, case.gt, num_pts=case.num_pts, with_score=False)
    # Drop the predictions of two samples: they count as empty.
    write_results(pred_p, case.tokens[2:], case.pred[2:])
    r = run_cli("--gt", str(gt_p), "--pred", str(pred_p), "--out", str(out_p))
    assert r.returncode == 0, r.stderr
    printed = json.loads(r.stdout)
    assert printed == json.loads(out_p.read_text())
    for key in ("mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE", "per_class_AP"):
        assert key in printed
    assert printed["counts"]["samples_without_predictions"] == 2
    pts = [np.asarray(n) for n in case.num_pts]
    expect = evaluate_detection(case.gt, [Boxes.empty()] * 2 + case.pred[2:], gt_num_pts=pts,
                                pred_sample_order=[*range(2, 30), 0, 1])
    assert printed["mAP"] == pytest.approx(expect.mAP, abs=1e-12)
    assert printed["NDS"] == pytest.approx(expect.NDS, abs=1e-12)


def test_cli_errors_are_one_line(tmp_path: Path):
    gt_p, pred_p = tmp_path / "gt.json", tmp_path / "pred.json"
    gt_p.write_text(json.dumps({"results": {"s1": [good_box(detection_score=None)]}}))
    pred_p.write_text(json.dumps(results_document(["s1", "zz"], [boxes([[1, 2]])] * 2)))
    r = run_cli("--gt", str(gt_p), "--pred", str(pred_p))
    assert r.returncode == 2 and "1 sample(s) are not in" in r.stderr and "'zz'" in r.stderr
    assert "Traceback" not in r.stderr
    r = run_cli("--gt", str(gt_p), "--pred", str(pred_p), "--ignore-unknown-samples")
    assert r.returncode == 0 and json.loads(r.stdout)["counts"]["unknown_samples_ignored"] == 1
    pred_p.write_text(json.dumps({"results": {"s1": [good_box(detection_name="ufo")]}}))
    r = run_cli("--gt", str(gt_p), "--pred", str(pred_p))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"{pred_p}: sample 's1', box 0: unknown detection_name 'ufo'" in r.stderr
    many = boxes(np.c_[np.arange(501.0), np.zeros(501)])
    pred_p.write_text(json.dumps(results_document(["s1"], [many])))
    r = run_cli("--gt", str(gt_p), "--pred", str(pred_p))
    assert r.returncode == 2 and "at most 500" in r.stderr
    assert run_cli("--gt", str(gt_p), "--pred", str(pred_p), "--truncate").returncode == 0


def test_cli_applies_devkit_filters_from_file_fields(tmp_path: Path):
    near = good_box(ego_translation=[10.0, 0.0, 0.0], num_pts=4)
    far = good_box(translation=[61, 2, 0], ego_translation=[60.0, 0.0, 0.0])
    empty = good_box(translation=[21, 2, 0], num_pts=0)  # GT without lidar/radar points
    gt_p, pred_p = tmp_path / "gt.json", tmp_path / "pred.json"
    gt_p.write_text(json.dumps({"results": {"s1": [near, far, empty]}}))
    pred_p.write_text(json.dumps({"results": {"s1": [
        {**near, "detection_score": 0.5}, {**far, "detection_score": 0.9}]}}))
    r = run_cli("--gt", str(gt_p), "--pred", str(pred_p))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["counts"]["gt_boxes"] == 1 and out["counts"]["pred_boxes"] == 1
    assert out["per_class_AP"]["car"] == pytest.approx(1.0)
