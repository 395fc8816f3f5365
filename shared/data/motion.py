"""How wrong constant-velocity extrapolation is on a dataset: the reason latency compensation
needs more than velocity. Computed from the ground-truth tracks as written in the tables."""

from __future__ import annotations

import numpy as np

from ..classes import DETECTION_CLASSES
from .reader import Dataset


def constant_velocity_error(
    ds: Dataset, horizons_s: tuple[float, ...] = (0.5, 1.0), min_speed: float = 0.5
) -> dict:
    """Mean / median / p90 displacement error of x + v*h against the true position at t + h,
    over every annotation of a moving agent (speed > min_speed) whose future is annotated."""
    tr = ds.tracks
    speed = np.linalg.norm(tr.velocity, axis=1)
    moving = np.isfinite(speed) & (speed > min_speed) & (tr.label >= 0)
    idx = np.flatnonzero(moving)
    out: dict = {"moving_annotations": len(idx), "horizons": {}}
    for h in horizons_s:
        future, valid = tr.future(tr.instance[idx], tr.timestamp[idx], np.array([h]))
        ok = valid[:, 0]
        pred = tr.translation[idx, :2] + tr.velocity[idx] * h
        err = np.linalg.norm(pred - future[:, 0], axis=1)[ok]
        labels = tr.label[idx][ok]
        per_class = {
            DETECTION_CLASSES[c]: round(float(err[labels == c].mean()), 4)
            for c in np.unique(labels)
        }
        out["horizons"][f"{h:g}s"] = {
            "count": int(ok.sum()),
            "mean_m": round(float(err.mean()), 4) if len(err) else None,
            "median_m": round(float(np.median(err)), 4) if len(err) else None,
            "p90_m": round(float(np.percentile(err, 90)), 4) if len(err) else None,
            "share_over_0.25m": round(float((err > 0.25).mean()), 4) if len(err) else None,
            "mean_by_class_m": per_class,
        }
    return out
