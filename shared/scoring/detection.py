"""The devkit's detection metrics of predictions at query keys, against the cached ground truth.

One function, shared by the scorer (online, offline, by age) and the training
evaluation, so a checkpoint's offline numbers mean what the benchmark's mean.
"""

from __future__ import annotations

import numpy as np

from ..boxes import Boxes
from ..metrics import DetectionConfig, evaluate_detection
from .ground_truth import GroundTruthCache

REPORTED = ("mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE", "per_class_AP")


def detection_metrics(
    gt_cache: GroundTruthCache,
    keys: list[tuple[str, int]],
    preds: list[Boxes],
    config: DetectionConfig | None = None,
) -> dict:
    """mAP, NDS, the true-positive errors and per-class AP over the keys that have ground truth
    (`samples` of them; `{"samples": 0}` if none has)."""
    gts, pts, ego, keep_pred = [], [], [], []
    for key, pred in zip(keys, preds, strict=True):
        g = gt_cache.get(*key)
        if g is None:
            continue
        gts.append(g[0])
        pts.append(g[1])
        ego.append(g[2])
        keep_pred.append(pred)
    if not gts:
        return {"samples": 0}
    m = evaluate_detection(
        gts, keep_pred, config, ego_xy=np.asarray(ego), gt_num_pts=pts, on_excess="truncate"
    )
    d = m.to_dict()
    return {k: d[k] for k in REPORTED} | {"samples": len(gts)}
