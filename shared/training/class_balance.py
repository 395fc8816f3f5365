"""Per-class loss weights from a training split's annotation counts.

mAP averages classes, so a bus counts as much as a car although the training world
holds 24x fewer bus boxes; with unweighted losses the rare classes get a 24x smaller
share of the gradient and their AP stays near 0. Weights (median / count) ** power
give them a larger share while the annotation-weighted mean stays 1, so the total
loss scale (and the tuned loss factors) are unchanged.
"""

from __future__ import annotations

import numpy as np

from ..data.reader import Dataset

MAX_WEIGHT_RATIO = 25.0  # clip: no class weighs more than this many times another


def class_annotation_counts(ds: Dataset, num_classes: int) -> np.ndarray:
    """Annotated boxes per detection class in the dataset's selected scenes."""
    tr = ds.tracks
    chosen = {s.token for s in ds.scenes}
    scene_of_sample = np.array([r["scene_token"] in chosen for r in ds.tables.rows["sample"]])
    keep = (tr.label >= 0) & scene_of_sample[tr.sample_index]
    return np.bincount(tr.label[keep], minlength=num_classes)[:num_classes]


def class_balanced_weights(counts: np.ndarray, power: float) -> tuple[float, ...]:
    """(median / count) ** power, clipped, scaled so sum(count * w) == sum(count)."""
    counts = np.asarray(counts, np.float64)
    if counts.sum() <= 0:
        raise ValueError("class balance needs annotated boxes; the split has none")
    present = counts > 0
    median = float(np.median(counts[present]))
    w = np.where(present, (median / np.maximum(counts, 1.0)) ** power, 0.0)
    w[~present] = w[present].max()  # a class absent from training: no evidence to scale by
    w = np.clip(w, w.max() / MAX_WEIGHT_RATIO, None)
    w *= counts.sum() / float((counts * w).sum())
    return tuple(round(float(x), 4) for x in w)
