"""Box geometry for display, all boxes at once: rotations, half sizes, BEV footprints, matches.

`Boxes.size` is (w, l, h) with the length along the yaw direction (nuScenes), while a
Rerun box's half sizes are along its own x, y, z: hence the swap in `half_sizes`.
"""

from __future__ import annotations

import numpy as np

from lasp.shared.boxes import Boxes
from lasp.shared.geometry import box_corners

MATCH_M = 2.0  # centre distance of a match: the middle nuScenes AP threshold


def quaternions_xyzw(yaw: np.ndarray) -> np.ndarray:
    """(N, 4) rotations by yaw about +z, in Rerun's x, y, z, w order."""
    half = np.asarray(yaw, np.float64) / 2
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1)


def half_sizes(boxes: Boxes) -> np.ndarray:
    """(N, 3) half extents along the box's x (length), y (width) and z (height)."""
    return boxes.size[:, [1, 0, 2]] / 2


def footprints(boxes: Boxes) -> np.ndarray:
    """(N, 4, 2) global x, y of the bottom corners, counter-clockwise from front-left."""
    return box_corners(boxes.center, boxes.size, boxes.yaw)[:, :4, :2]


def heading_ticks(boxes: Boxes) -> np.ndarray:
    """(N, 2, 2) global x, y of a segment from each box's centre to the middle of its front."""
    c, s = np.cos(boxes.yaw), np.sin(boxes.yaw)
    front = boxes.center[:, :2] + (boxes.size[:, 1] / 2)[:, None] * np.stack([c, s], axis=-1)
    return np.stack([boxes.center[:, :2], front], axis=1)


def to_ego(points: np.ndarray, ego_to_global: np.ndarray) -> np.ndarray:
    """Global x, y (..., 2) into the ego frame (x forward, y left) of a 4x4 pose."""
    r = ego_to_global[:2, :2]
    return (np.asarray(points, np.float64) - ego_to_global[:2, 3]) @ r


def matched_count(gt: Boxes, pred: Boxes, dist_m: float = MATCH_M) -> int:
    """GT boxes with a predicted box of the same class within `dist_m` (centre, BEV).

    A plain count for a plot, not the devkit's greedy matching: one prediction may be
    near two GT boxes.
    """
    if not len(gt) or not len(pred):
        return 0
    d = np.linalg.norm(gt.center[:, None, :2] - pred.center[None, :, :2], axis=-1)
    same = gt.label[:, None] == pred.label[None, :]
    return int(np.any(same & (d <= dist_m), axis=1).sum())
