"""Ground truth at query times, from the dataroot (never from the bus), cached per (scene, t).

The scorer, `lasp score` and the training evaluation (shared/training/evaluate.py)
all look ground truth up here, so their numbers mean the same thing.
"""

from __future__ import annotations

import numpy as np

from ..boxes import Boxes
from ..classes import DETECTION_CLASSES
from ..data.errors import DatasetError
from ..data.reader import Dataset
from ..metrics import in_range

GroundTruth = tuple[Boxes, np.ndarray, np.ndarray]  # boxes, lidar points per box, ego xy


class GroundTruthCache:
    """GT per (scene, t), with the devkit's filters' inputs (ego position, point counts)."""

    def __init__(self, ds: Dataset) -> None:
        self.ds = ds
        self._cache: dict[tuple[str, int], GroundTruth | None] = {}
        self._instance: dict[tuple[str, int], np.ndarray] = {}
        self.missing = 0

    def get(self, scene: str, t: int) -> GroundTruth | None:
        key = (scene, int(t))
        if key not in self._cache:
            try:
                frame = self.ds.frame_at(scene, t)
            except DatasetError:
                self.missing += 1
                self._cache[key] = None
                return None
            gt = self.ds.ground_truth(frame)
            self._cache[key] = (gt.boxes, gt.num_pts, frame.ego_to_global[:2, 3].copy())
            self._instance[key] = gt.instance
        return self._cache[key]

    def tracked(self, scene: str, t: int) -> tuple[Boxes, np.ndarray] | None:
        """GT boxes at t with their instance ids (what the oracle follows from frame to
        frame), None where the dataroot has no frame at t."""
        g = self.get(scene, t)
        return None if g is None else (g[0], self._instance[(scene, int(t))])

    def with_future(self, scene: str, t: int, times: np.ndarray) -> Boxes | None:
        """GT boxes at t whose traj holds their future at `times` (NaN where unknown)."""
        try:
            frame = self.ds.frame_at(scene, t)
        except DatasetError:
            return None
        gt = self.ds.ground_truth(frame)
        xy, valid = self.ds.tracks.future(gt.instance, np.full(len(gt.instance), t), times)
        xy = np.where(valid[..., None], xy, np.nan)
        n = len(gt.boxes)
        b = gt.boxes
        return Boxes(
            b.center,
            b.size,
            b.yaw,
            b.velocity,
            b.label,
            b.score,
            b.attribute,
            traj=xy.reshape(n, 1, len(times), 2),
            traj_prob=np.ones((n, 1)),
            traj_times=np.asarray(times, np.float64),
        )


def scored_classes(gt_cache: GroundTruthCache, keys: list[tuple[str, int]]) -> tuple[str, ...]:
    """Classes with ground truth (in range, seen) at any query: what mAP and NDS average over.

    The devkit averages over all ten classes, scoring a class without ground truth as AP 0;
    a short synthetic run need not contain every class, so such classes are left out
    (and listed in the report) rather than counted as failures.
    """
    present: set[int] = set()
    for key in keys:
        g = gt_cache.get(*key)
        if g is None or not len(g[0]):
            continue
        boxes, pts, ego = g
        ok = in_range(boxes, np.linalg.norm(boxes.center[:, :2] - ego, axis=1)) & (pts != 0)
        present.update(np.unique(boxes.label[ok]).tolist())
    return tuple(c for i, c in enumerate(DETECTION_CLASSES) if i in present)
