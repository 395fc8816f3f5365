"""Trajectory metrics of multimodal predictions: minADE, minFDE and miss rate, vectorised.

Definitions (nuScenes prediction challenge, top-k modes by probability):
* ADE of a mode: mean L2 over the valid future steps; FDE: L2 at the last valid step;
  minADE_k / minFDE_k: the smallest over the k most likely modes (each on its own);
* a box is a miss when every one of its k modes strays farther than `miss_threshold`
  (2 m) from the GT at some valid step; miss rate = misses / scored boxes.
Boxes without any valid GT step are not scored. For detections, trajectories are
scored on true positives: predictions matched to GT by the detection matcher.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..boxes import Boxes
from ..classes import DETECTION_CLASSES
from .detection import flatten
from .matching import devkit_rank, greedy_match


@dataclass(frozen=True)
class TrajectoryMetrics:
    min_ade: float
    min_fde: float
    miss_rate: float
    count: int  # boxes scored
    k: int | None  # modes considered (None: all)
    miss_threshold: float
    unscored_matches: int = 0  # matched pairs without a predicted trajectory or GT future

    def to_dict(self) -> dict:
        def clean(x: float) -> float | None:
            return None if np.isnan(x) else float(x)

        return {"minADE": clean(self.min_ade), "minFDE": clean(self.min_fde),
                "miss_rate": clean(self.miss_rate), "count": self.count, "k": self.k,
                "miss_threshold_m": self.miss_threshold,
                "unscored_matches": self.unscored_matches}


def trajectory_errors(
    pred: np.ndarray,
    gt: np.ndarray,
    valid: np.ndarray | None = None,
    prob: np.ndarray | None = None,
    k: int | None = None,
    miss_threshold: float = 2.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-box (minADE, minFDE, miss, scored) of pred (N, M, S, 2) against gt (N, S, 2).

    valid (N, S) marks GT steps that exist (default: finite GT); prob (N, M) ranks
    modes for top-k. Unscored boxes (no valid step) get NaN and miss False.
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    n, m, s, _ = pred.shape
    if gt.shape != (n, s, 2):
        raise ValueError(f"gt has shape {gt.shape}, expected ({n}, {s}, 2)")
    finite = np.isfinite(gt).all(-1)
    valid = finite if valid is None else np.asarray(valid, dtype=bool) & finite
    if valid.shape != (n, s):
        raise ValueError(f"valid has shape {valid.shape}, expected ({n}, {s})")
    if k is not None and k < m:
        if prob is None:
            raise ValueError("top-k needs mode probabilities")
        top = np.argsort(-np.asarray(prob), axis=1, kind="stable")[:, :k]
        pred = np.take_along_axis(pred, top[:, :, None, None], axis=1)
    d = np.linalg.norm(pred - np.nan_to_num(gt)[:, None], axis=-1)  # (N, K, S)
    d = np.where(np.isnan(d), np.inf, d)  # a NaN prediction never hits
    dv = np.where(valid[:, None, :], d, 0.0)
    count = valid.sum(1)
    scored = count > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        ade = dv.sum(axis=2) / np.maximum(count, 1)[:, None]
    last = s - 1 - np.argmax(valid[:, ::-1], axis=1)
    fde = np.take_along_axis(d, last[:, None, None], axis=2)[..., 0]
    worst = dv.max(axis=2)
    miss = (worst > miss_threshold).all(axis=1) & scored
    min_ade = np.where(scored, ade.min(axis=1), np.nan)
    min_fde = np.where(scored, fde.min(axis=1), np.nan)
    return min_ade, min_fde, miss, scored


def resample(traj: np.ndarray, times: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Linear interpolation of trajectories (..., S, 2) from step times to `at`; NaN outside."""
    times = np.asarray(times, dtype=np.float64)
    at = np.asarray(at, dtype=np.float64)
    if times.shape == at.shape and np.array_equal(times, at):
        return traj
    j = np.clip(np.searchsorted(times, at, side="right") - 1, 0, len(times) - 2)
    u = (at - times[j]) / (times[j + 1] - times[j])
    out = traj[..., j, :] * (1 - u)[:, None] + traj[..., j + 1, :] * u[:, None]
    outside = (at < times[0]) | (at > times[-1])
    out[..., outside, :] = np.nan
    return out


def match_boxes(
    gt: Sequence[Boxes], pred: Sequence[Boxes], dist_th: float = 2.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """True-positive pairs by the devkit's greedy matcher (same class and sample, BEV centre
    distance < dist_th, scores descending). Returns (sample, gt index, pred index), the
    indices within the sample."""
    g, gs = flatten(gt)
    p, ps = flatten(pred)
    n_cls = len(DETECTION_CLASSES)
    match, _ = greedy_match(g.center[:, :2], gs * n_cls + g.label, p.center[:, :2],
                            ps * n_cls + p.label, devkit_rank(p.score), [dist_th])
    pi = np.flatnonzero(match[0] >= 0)
    gi = match[0, pi]
    g_first = np.r_[0, np.cumsum([len(b) for b in gt])][:-1]
    p_first = np.r_[0, np.cumsum([len(b) for b in pred])][:-1]
    sample = ps[pi]
    return sample, gi - g_first[sample], pi - p_first[sample]


def evaluate_trajectories(
    gt: Sequence[Boxes],
    pred: Sequence[Boxes],
    *,
    dist_th: float = 2.0,
    k: int | None = None,
    miss_threshold: float = 2.0,
) -> TrajectoryMetrics:
    """Trajectory metrics over matched true positives.

    The GT future is gt[i].traj[:, 0] at gt[i].traj_times (NaN = step missing);
    predictions are resampled to the GT step times when theirs differ.
    """
    sample, gi, pi = match_boxes(gt, pred, dist_th)
    ades, fdes, misses, unscored = [], [], [], 0
    for i in np.unique(sample):
        g, p = gt[i], pred[i]
        sel = sample == i
        if g.traj is None or p.traj is None:
            unscored += int(sel.sum())
            continue
        future = g.traj[gi[sel], 0]
        modes = resample(p.traj[pi[sel]], p.traj_times, g.traj_times)
        a, f, m, ok = trajectory_errors(modes, future, prob=p.traj_prob[pi[sel]], k=k,
                                        miss_threshold=miss_threshold)
        unscored += int((~ok).sum())
        ades.append(a[ok])
        fdes.append(f[ok])
        misses.append(m[ok])
    ade = np.concatenate(ades) if ades else np.zeros(0)
    n = len(ade)
    return TrajectoryMetrics(
        min_ade=float(ade.mean()) if n else float("nan"),
        min_fde=float(np.concatenate(fdes).mean()) if n else float("nan"),
        miss_rate=float(np.concatenate(misses).mean()) if n else float("nan"),
        count=n, k=k, miss_threshold=miss_threshold, unscored_matches=unscored,
    )
