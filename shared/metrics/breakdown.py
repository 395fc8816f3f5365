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


def error_breakdown(
    gts: Sequence[Boxes], preds: Sequence[Boxes], ego_xy: Sequence[np.ndarray],
    match_m: float = 2.0, score_floor: float = 0.3,
) -> dict:
    """Median errors of matched pairs over frames (gts[i], preds[i], ego position (2,))."""
    n_cls = len(DETECTION_CLASSES)
    gt = concat_boxes(list(gts))
    pr = concat_boxes(list(preds))
    g_frame = np.repeat(np.arange(len(gts)), [len(g) for g in gts])
    p_frame = np.repeat(np.arange(len(preds)), [len(p) for p in preds])
    keep = pr.score >= score_floor
    pr, p_frame = pr.select(keep), p_frame[keep]
    result: dict = {"match_m": match_m, "score_floor": score_floor,
                    "predicted_speed": {}, "gt_pairs": 0}
    speed_pred = np.hypot(pr.velocity[:, 0], pr.velocity[:, 1])
    if len(speed_pred):
        result["predicted_speed"] = {f"p{q}": float(np.percentile(speed_pred, q))
                                     for q in (50, 90, 99)}
    if len(gt) == 0 or len(pr) == 0:
        return result
    match, dist = greedy_match(gt.center[:, :2], g_frame * n_cls + gt.label,
                               pr.center[:, :2], p_frame * n_cls + pr.label,
                               devkit_rank(pr.score), [match_m])
    pi = np.flatnonzero(match[0] >= 0)
    if len(pi) == 0:
        return result
    gi = match[0, pi]
    g, p = gt.select(gi), pr.select(pi)
    origin = np.asarray(ego_xy, np.float64)[:, :2][g_frame[gi]]
    gt_speed = np.hypot(g.velocity[:, 0], g.velocity[:, 1])
    known = np.isfinite(gt_speed)
    dv = p.velocity - g.velocity
    p_speed = speed_pred[pi]
    errs = {
        "trans_err_m": dist[0, pi],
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
