"""The devkit's box filters and the per-sample box cap, on `Boxes`.

The devkit filters GT and predictions alike by each class's range from the ego
(strictly closer than the range), drops GT boxes that no lidar or radar point hit,
and drops bicycles / motorcycles parked in bicycle racks. The caller supplies what
only the dataset knows: the ego position per sample, the point counts, the racks.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np

from ..boxes import Boxes
from ..classes import CLASS_INDEX, CLASS_RANGE_M, DETECTION_CLASSES


class TooManyBoxesError(ValueError):
    """A sample has more predictions than the benchmark allows (the devkit refuses the file)."""


def _range_per_label(class_range: Mapping[str, float] | None) -> np.ndarray:
    ranges = dict(CLASS_RANGE_M if class_range is None else class_range)
    return np.array([float(ranges.get(c, np.inf)) for c in DETECTION_CLASSES])


def ego_distance(boxes: Boxes, ego_xy: np.ndarray) -> np.ndarray:
    """BEV distance of each box centre from the ego position (x, y), as the devkit's ego_dist."""
    dx = boxes.center[:, 0] - float(ego_xy[0])
    dy = boxes.center[:, 1] - float(ego_xy[1])
    return np.sqrt(dx**2 + dy**2)


def in_range(
    boxes: Boxes, ego_dist: np.ndarray, class_range: Mapping[str, float] | None = None
) -> np.ndarray:
    """Mask of boxes strictly closer to the ego than their class's range."""
    return np.asarray(ego_dist) < _range_per_label(class_range)[boxes.label]


def filter_by_ego_distance(
    boxes: Boxes, ego_dist: np.ndarray, class_range: Mapping[str, float] | None = None
) -> Boxes:
    """Keep boxes strictly closer to the ego than their class's range."""
    return boxes.select(in_range(boxes, ego_dist, class_range))


def filter_by_range(
    boxes: Boxes, ego_xy: np.ndarray, class_range: Mapping[str, float] | None = None
) -> Boxes:
    """Keep boxes within their class's range of the ego position (x, y) of their sample."""
    return filter_by_ego_distance(boxes, ego_distance(boxes, ego_xy), class_range)


def filter_zero_points(boxes: Boxes, num_pts: np.ndarray) -> Boxes:
    """Drop GT boxes with zero lidar + radar points; -1 means unknown and is kept (devkit)."""
    num_pts = np.asarray(num_pts)
    if num_pts.shape != (len(boxes),):
        raise ValueError(f"num_pts has shape {num_pts.shape}, expected ({len(boxes)},)")
    return boxes.select(num_pts != 0)


def filter_bike_racks(boxes: Boxes, racks: Boxes) -> Boxes:
    """Drop bicycles and motorcycles whose centre lies in a bicycle-rack box (bounds inclusive)."""
    cycles = np.isin(boxes.label, [CLASS_INDEX["bicycle"], CLASS_INDEX["motorcycle"]])
    if len(racks) == 0 or not cycles.any():
        return boxes
    rel = boxes.center[:, None, :] - racks.center[None, :, :]  # (N, R, 3)
    c, s = np.cos(racks.yaw)[None], np.sin(racks.yaw)[None]
    local_x = c * rel[..., 0] + s * rel[..., 1]
    local_y = -s * rel[..., 0] + c * rel[..., 1]
    half = racks.size[None] / 2  # w, l, h
    inside = (
        (np.abs(local_x) <= half[..., 1])
        & (np.abs(local_y) <= half[..., 0])
        & (np.abs(rel[..., 2]) <= half[..., 2])
    ).any(axis=1)
    return boxes.select(~(cycles & inside))


def cap_boxes_per_sample(
    pred: Sequence[Boxes],
    max_boxes: int = 500,
    mode: Literal["error", "truncate"] = "error",
    tokens: Sequence[str] | None = None,
) -> list[Boxes]:
    """Enforce the per-sample limit on predictions.

    "error" refuses the set as the devkit does; "truncate" keeps the `max_boxes`
    highest-scoring boxes of a sample (earlier boxes win equal scores), for live
    detectors that do not cap their own output.
    """
    out = []
    for i, boxes in enumerate(pred):
        if len(boxes) <= max_boxes:
            out.append(boxes)
            continue
        if mode == "error":
            name = tokens[i] if tokens is not None else f"#{i}"
            raise TooManyBoxesError(
                f"sample {name} has {len(boxes)} predictions; at most {max_boxes} are allowed"
            )
        if mode != "truncate":
            raise ValueError(f"unknown mode {mode!r}")
        keep = np.sort(np.argsort(-boxes.score, kind="stable")[:max_boxes])
        out.append(boxes.select(keep))
    return out
