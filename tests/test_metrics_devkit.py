"""Agreement with the official nuscenes-devkit on random GT / prediction sets (|diff| < 1e-6).

The devkit runs in its own venv (tests/helpers/devkit.py) on the same results files;
its own loaders, filters and DetectionEval.evaluate() score them.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.devkit import devkit_python, run_devkit_detection
from helpers.metrics_cases import random_case

from lasp.shared.metrics import evaluate_detection
from lasp.shared.metrics.results_io import load_results, write_results

pytestmark = pytest.mark.slow
TOL = 1e-6


@pytest.fixture(scope="module")
def devkit() -> Path:
    python, why = devkit_python()
    if python is None:
        pytest.skip(f"nuscenes-devkit venv unavailable: {why}")
    return python


def close(a: float, b: float) -> bool:
    if a is None or b is None or (isinstance(a, float) and math.isnan(a)):
        return (a is None or math.isnan(a)) and (b is None or math.isnan(b))
    return abs(a - b) < TOL


def compare(ours: dict, theirs: dict) -> list[str]:
    """Every number of the devkit's serialised DetectionMetrics against ours; the mismatches."""
    bad = []
    for c, aps in theirs["label_aps"].items():
        for th, v in aps.items():
            if not close(ours["label_aps"][c][float(th)], v):
                bad.append(f"AP {c}@{th}: {ours['label_aps'][c][float(th)]} vs {v}")
    for c, errs in theirs["label_tp_errors"].items():
        for m, v in errs.items():
            if not close(ours["label_tp_errors"][c][m], v):
                bad.append(f"{m} {c}: {ours['label_tp_errors'][c][m]} vs {v}")
    for key in ("mean_dist_aps", "tp_errors", "tp_scores"):
        for k, v in theirs[key].items():
            if not close(ours[key][k], v):
                bad.append(f"{key}[{k}]: {ours[key][k]} vs {v}")
    for key in ("mean_ap", "nd_score"):
        if not close(ours[key], theirs[key]):
            bad.append(f"{key}: {ours[key]} vs {theirs[key]}")
    return bad


def ours_as_devkit(m) -> dict:
    return {"label_aps": m.label_aps, "label_tp_errors": m.label_tp_errors,
            "mean_dist_aps": m.mean_dist_aps, "tp_errors": m.tp_errors,
            "tp_scores": m.tp_scores, "mean_ap": m.mean_ap, "nd_score": m.nd_score}


CASES = {
    "ties+filters": dict(n_samples=300, seed=11, quantise_scores=True),
    "crowded": dict(n_samples=200, seed=12, gt_per_sample=60, fp_per_sample=60),
    "sparse+more-empty-classes": dict(n_samples=250, seed=13, gt_per_sample=4,
                                      fp_per_sample=3, empty_classes=(3, 4, 6)),
}


@pytest.mark.parametrize("name", list(CASES))
def test_agrees_with_devkit(devkit: Path, tmp_path: Path, name: str):
    case = random_case(**CASES[name])
    use_filters = name != "crowded"
    gt_p, pred_p, ego_p = tmp_path / "gt.json", tmp_path / "pred.json", tmp_path / "ego.json"
    write_results(gt_p, case.tokens, case.gt, num_pts=case.num_pts if use_filters else None,
                  with_score=False)
    write_results(pred_p, case.tokens, case.pred)
    ego_p.write_text(json.dumps({t: e.tolist() for t, e in zip(case.tokens, case.ego_xy,
                                                                 strict=True)}))
    theirs = run_devkit_detection(devkit, gt_p, pred_p, ego_p if use_filters else None)

    gt, pred = load_results(gt_p, require_score=False), load_results(pred_p)
    m = evaluate_detection(gt.boxes, pred.boxes, ego_xy=case.ego_xy if use_filters else None,
                           gt_num_pts=gt.num_pts if use_filters else None)
    assert compare(ours_as_devkit(m), theirs["metrics"]) == []
    assert 0.05 < m.mAP < 0.95  # a case that exercises the curves, not a degenerate one


def test_cli_agrees_with_devkit_on_shuffled_prediction_file(devkit: Path, tmp_path: Path):
    """The prediction file lists samples in another order (it breaks score ties in the devkit)."""
    case = random_case(n_samples=150, seed=21, quantise_scores=True)
    perm = np.random.default_rng(0).permutation(len(case.tokens))
    gt_p, pred_p = tmp_path / "gt.json", tmp_path / "pred.json"
    write_results(gt_p, case.tokens, case.gt, num_pts=case.num_pts, with_score=False)
    write_results(pred_p, [case.tokens[i] for i in perm], [case.pred[i] for i in perm])
    theirs = run_devkit_detection(devkit, gt_p, pred_p)["metrics"]
    r = subprocess.run([sys.executable, "-m", "lasp.cli", "metrics", "--gt", str(gt_p),
                        "--pred", str(pred_p)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    ours = json.loads(r.stdout)
    assert abs(ours["mAP"] - theirs["mean_ap"]) < TOL
    assert abs(ours["NDS"] - theirs["nd_score"]) < TOL
    for c, v in theirs["mean_dist_aps"].items():
        assert abs(ours["per_class_AP"][c] - v) < TOL
    short = {"trans_err": "mATE", "scale_err": "mASE", "orient_err": "mAOE",
             "vel_err": "mAVE", "attr_err": "mAAE"}
    for m, v in theirs["tp_errors"].items():
        assert abs(ours[short[m]] - v) < TOL
