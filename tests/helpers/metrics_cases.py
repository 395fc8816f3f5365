"""Random but nuScenes-like GT / prediction sets, for agreement tests and benchmarks
(bench/bench_metrics.py puts tests/ on its path for it).

Not a world model: boxes scattered around an ego position, detections made from
GT by noise, duplicates, class confusion and false positives, with the awkward
cases the devkit has rules for (classes without GT, NaN GT velocities, missing
attributes, boxes out of range, GT without points, barriers turned by pi, equal
scores).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lasp.shared.boxes import Boxes
from lasp.shared.classes import ATTRIBUTE_INDEX, CLASS_ATTRIBUTES, DETECTION_CLASSES

_TYPICAL_WLH = np.array([
    [1.9, 4.6, 1.7], [2.5, 6.9, 2.8], [2.9, 11.0, 3.5], [2.9, 12.0, 3.9], [2.8, 6.4, 3.2],
    [0.7, 0.7, 1.8], [0.8, 2.1, 1.5], [0.6, 1.7, 1.3], [0.4, 0.4, 1.1], [2.5, 0.5, 1.0],
])
_CLASS_FREQ = np.array([0.42, 0.08, 0.02, 0.0, 0.0, 0.2, 0.03, 0.03, 0.1, 0.12])
_CLASS_ATTRS = [np.array([ATTRIBUTE_INDEX[a] for a in CLASS_ATTRIBUTES[c]], dtype=np.int64)
                for c in DETECTION_CLASSES]


@dataclass
class SyntheticCase:
    tokens: list[str]
    gt: list[Boxes]
    pred: list[Boxes]
    ego_xy: np.ndarray  # (S, 2)
    num_pts: list[np.ndarray]  # per GT box, some zero


def _random_gt(rng: np.random.Generator, n: int, ego: np.ndarray, freq: np.ndarray) -> Boxes:
    label = rng.choice(len(DETECTION_CLASSES), size=n, p=freq / freq.sum())
    r = rng.uniform(0, 60, n)
    phi = rng.uniform(-np.pi, np.pi, n)
    center = np.stack([ego[0] + r * np.cos(phi), ego[1] + r * np.sin(phi),
                       rng.normal(1.0, 0.3, n)], axis=1)
    size = _TYPICAL_WLH[label] * rng.uniform(0.8, 1.2, (n, 3))
    vel = rng.normal(0, 3, (n, 2)) * (rng.random((n, 1)) < 0.5)
    vel[rng.random(n) < 0.03] = np.nan
    attribute = np.full(n, -1, dtype=np.int64)
    for c, choices in enumerate(_CLASS_ATTRS):
        m = (label == c) & (rng.random(n) > 0.05)
        if len(choices) and m.any():
            attribute[m] = rng.choice(choices, size=int(m.sum()))
    return Boxes(center=center, size=size, yaw=rng.uniform(-np.pi, np.pi, n), velocity=vel,
                 label=label.astype(np.int64), score=np.ones(n), attribute=attribute)


def _detections(rng: np.random.Generator, gt: Boxes, ego: np.ndarray, n_fp: int,
                freq: np.ndarray, quantise: bool) -> Boxes:
    n = len(gt)
    det = gt.select(rng.random(n) < 0.8)
    dup = det.select(rng.random(len(det)) < 0.15)
    m = len(det) + len(dup)
    parts = [det, dup]
    base = Boxes(
        center=np.concatenate([p.center for p in parts]).reshape(-1, 3),
        size=np.concatenate([p.size for p in parts]).reshape(-1, 3),
        yaw=np.concatenate([p.yaw for p in parts]),
        velocity=np.nan_to_num(np.concatenate([p.velocity for p in parts]).reshape(-1, 2)),
        label=np.concatenate([p.label for p in parts]),
        score=np.ones(m),
        attribute=np.concatenate([p.attribute for p in parts]),
    )
    sigma = np.where(rng.random(m) < 0.1, 2.5, 0.4)
    center = base.center + rng.normal(0, 1, (m, 3)) * sigma[:, None]
    size = base.size * rng.uniform(0.75, 1.3, (m, 3))
    yaw = base.yaw + rng.normal(0, 0.2, m) + np.pi * (rng.random(m) < 0.1)
    vel = base.velocity + rng.normal(0, 0.8, (m, 2))
    label = base.label.copy()
    swap = rng.random(m) < 0.05
    label[swap] = rng.integers(0, len(DETECTION_CLASSES), int(swap.sum()))
    attribute = base.attribute.copy()
    wrong = rng.random(m) < 0.2
    attribute[wrong] = rng.integers(-1, len(ATTRIBUTE_INDEX), int(wrong.sum()))
    score = np.clip(rng.beta(5, 2, m) - 0.3 * (np.arange(m) >= len(det)), 0.01, 1)
    fp = _random_gt(rng, n_fp, ego, freq)
    fp_score = rng.beta(1.5, 5, n_fp)
    out = Boxes(
        center=np.concatenate([center, fp.center]), size=np.concatenate([size, fp.size]),
        yaw=np.concatenate([yaw, fp.yaw]),
        velocity=np.concatenate([vel, np.nan_to_num(fp.velocity)]),
        label=np.concatenate([label, fp.label]), score=np.concatenate([score, fp_score]),
        attribute=np.concatenate([attribute, fp.attribute]),
    )
    if quantise:
        out = Boxes(**{**out.__dict__, "score": np.round(out.score, 2)})
    return out.select(rng.permutation(len(out)))


def random_case(
    n_samples: int, seed: int = 0, gt_per_sample: float = 30.0, fp_per_sample: float = 25.0,
    quantise_scores: bool = False, empty_classes: tuple[int, ...] = (3, 4),
) -> SyntheticCase:
    """A random case of `n_samples` samples; `empty_classes` get no GT (trailer and
    construction vehicle by default, trailer still gets false positives)."""
    rng = np.random.default_rng(seed)
    freq = _CLASS_FREQ.copy()
    freq[list(empty_classes)] = 0.0
    fp_freq = freq + 0.02  # false positives of every class, even those without GT ...
    if 4 in empty_classes:
        fp_freq[4] = 0.0  # ... but one class with neither GT nor predictions
    tokens = [f"s{seed}_{i:05d}" for i in range(n_samples)]
    ego = rng.uniform(-500, 500, (n_samples, 2))
    gts, preds, pts = [], [], []
    for i in range(n_samples):
        g = _random_gt(rng, int(rng.poisson(gt_per_sample)), ego[i], freq)
        gts.append(g)
        p = _detections(rng, g, ego[i], int(rng.poisson(fp_per_sample)), fp_freq, quantise_scores)
        preds.append(p)
        pts.append(np.where(rng.random(len(g)) < 0.05, 0, rng.integers(1, 500, len(g))))
    return SyntheticCase(tokens, gts, preds, ego, pts)
