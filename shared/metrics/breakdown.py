"""Where a detector's errors come from: matched-pair errors by GT speed, distance and class.

mAVE averages velocity errors over all matched boxes, in a world where most
objects stand still; it cannot tell a model that predicts 0 m/s for everything
from one that measures motion. This breaks the matched pairs (same class, BEV
centre within `match_m`, greedy by score as the devkit does, predictions above
`score_floor`) down by GT speed, ego distance and class, with medians.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from ..boxes import Boxes
from ..classes import DETECTION_CLASSES
from .detection import concat_boxes
from .matching import devkit_rank, greedy_match

SPEED_BINS = (0.0, 0.5, 1.0, 3.0, 8.0, np.inf)  # m/s
DISTANCE_BINS = (0.0, 10.0, 20.0, 30.0, 40.0, np.inf)  # m from the ego
# the report's per-method bins: standing, walking, urban and fast traffic
ONLINE_SPEED_BINS = (0.0, 1.0, 3.0, 8.0, np.inf)  # m/s


def _bin_label(lo: float, hi: float, unit: str) -> str:
    return f"{lo:g}+ {unit}" if not np.isfinite(hi) else f"{lo:g}-{hi:g} {unit}"


def _medians(mask_rows: dict[str, np.ndarray], errs: dict[str, np.ndarray]) -> dict:
    out = {}
    for label, m in mask_rows.items():
        row: dict = {"pairs": int(m.sum())}
        for name, e in errs.items():
            row[name] = float(np.median(e[m])) if m.any() else None
        out[label] = row
    return out


def _matched_pairs(
    gts: Sequence[Boxes], preds: Sequence[Boxes], match_m: float, score_floor: float,
) -> tuple[Boxes, Boxes, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(gt, pred, g_frame, gi, pi, dist): all frames' boxes concatenated (predictions under
    the score floor dropped) and the devkit-greedy pairs (GT index, prediction index, BEV
    centre distance), one matching pass over every frame at once."""
    n_cls = len(DETECTION_CLASSES)
    gt = concat_boxes(list(gts))
    pr = concat_boxes(list(preds))
    g_frame = np.repeat(np.arange(len(gts)), [len(g) for g in gts])
    p_frame = np.repeat(np.arange(len(preds)), [len(p) for p in preds])
    keep = pr.score >= score_floor
    pr, p_frame = pr.select(keep), p_frame[keep]
    none = np.zeros(0, np.int64)
    if len(gt) == 0 or len(pr) == 0:
        return gt, pr, g_frame, none, none, np.zeros(0)
    match, dist = greedy_match(gt.center[:, :2], g_frame * n_cls + gt.label,
                               pr.center[:, :2], p_frame * n_cls + pr.label,
                               devkit_rank(pr.score), [match_m])
    pi = np.flatnonzero(match[0] >= 0)
    return gt, pr, g_frame, match[0, pi], pi, dist[0, pi]


def error_breakdown(
    gts: Sequence[Boxes], preds: Sequence[Boxes], ego_xy: Sequence[np.ndarray],
    match_m: float = 2.0, score_floor: float = 0.3,
) -> dict:
    """Median errors of matched pairs over frames (gts[i], preds[i], ego position (2,))."""
    gt, pr, g_frame, gi, pi, pair_dist = _matched_pairs(gts, preds, match_m, score_floor)
    result: dict = {"match_m": match_m, "score_floor": score_floor,
                    "predicted_speed": {}, "gt_pairs": 0}
    speed_pred = np.hypot(pr.velocity[:, 0], pr.velocity[:, 1])
    if len(speed_pred):
        result["predicted_speed"] = {f"p{q}": float(np.percentile(speed_pred, q))
                                     for q in (50, 90, 99)}
    if len(pi) == 0:
        return result
    g, p = gt.select(gi), pr.select(pi)
    origin = np.asarray(ego_xy, np.float64)[:, :2][g_frame[gi]]
    gt_speed = np.hypot(g.velocity[:, 0], g.velocity[:, 1])
    known = np.isfinite(gt_speed)
    dv = p.velocity - g.velocity
    p_speed = speed_pred[pi]
    errs = {
        "trans_err_m": pair_dist,
        "vel_err_mps": np.hypot(dv[:, 0], dv[:, 1]),
        "speed_err_mps": np.abs(p_speed - gt_speed),
        "pred_speed_mps": p_speed,
    }
    rng = np.hypot(*(g.center[:, :2] - origin).T)
    by_speed = {_bin_label(lo, hi, "m/s"): known & (gt_speed >= lo) & (gt_speed < hi)
                for lo, hi in itertools.pairwise(SPEED_BINS)}
    by_speed["moving > 1 m/s"] = known & (gt_speed > 1.0)
    by_dist = {_bin_label(lo, hi, "m"): (rng >= lo) & (rng < hi)
               for lo, hi in itertools.pairwise(DISTANCE_BINS)}
    by_class = {name: g.label == c for c, name in enumerate(DETECTION_CLASSES)
                if (g.label == c).any()}
    velocity_errs = {k: v for k, v in errs.items() if k != "trans_err_m"}
    result |= {
        "gt_pairs": len(pi),
        "by_speed": _medians(by_speed, velocity_errs),
        "by_distance": _medians(by_dist, errs),
        "by_class": _medians(by_class, errs),
    }
    return result


def displacement_by_speed(
    gts: Sequence[Boxes], preds: Sequence[Boxes], match_m: float = 2.0,
    score_floor: float = 0.3, bins: Sequence[float] = ONLINE_SPEED_BINS,
) -> dict:
    """Centre (displacement) error of matched pairs per GT-speed bin, over frames.

    Where latency hurts is in how far a moving object's box trails it; mAP over all
    objects hides that under the parked cars. Per bin: the GT boxes of that speed (`gt`),
    how many of them a prediction matched (`pairs`, same class, BEV centre within
    `match_m`, greedy by score as the devkit does, predictions at or above `score_floor`),
    `recall` = pairs / gt, and the median and mean BEV centre error of those pairs in
    metres (None where there is no pair). GT of unknown speed (NaN velocity) is in no bin.
    """
    gt, _, _, gi, _, dist = _matched_pairs(gts, preds, match_m, score_floor)
    edges = np.asarray(bins, np.float64)
    speed = np.hypot(gt.velocity[:, 0], gt.velocity[:, 1])
    # bin of each GT box, -1 where its speed is unknown or below the first edge
    gt_bin = np.where(np.isfinite(speed), np.searchsorted(edges, speed, side="right") - 1, -1)
    gt_bin = np.where(gt_bin >= len(edges) - 1, -1, gt_bin)
    pair_bin = gt_bin[gi]
    n_bins = len(edges) - 1
    gt_count = np.bincount(gt_bin[gt_bin >= 0], minlength=n_bins)
    out: dict = {"match_m": match_m, "score_floor": score_floor, "bins": {}}
    for b, (lo, hi) in enumerate(itertools.pairwise(edges)):
        d = dist[pair_bin == b]
        n_gt = int(gt_count[b])
        out["bins"][_bin_label(lo, hi, "m/s")] = {
            "gt": n_gt,
            "pairs": len(d),
            "recall": len(d) / n_gt if n_gt else None,
            "median_m": float(np.median(d)) if len(d) else None,
            "mean_m": float(d.mean()) if len(d) else None,
        }
    return out
