"""The oracle compensator: detections moved by the true motion of what they detected.

For analysis only, never a method a deployment could run: it reads ground truth,
which never travels on the bus, so it lives scorer-side (shared/scoring/score.py
builds it from the run log). Each detection is matched to the ground truth at its
own data time t0 (same class, BEV centre within `match_m`, greedy by score as the
devkit does) and moved by that object's ground-truth displacement and turn from t0
to the query time; an unmatched box, or one whose object is gone by then, stays
where it is. The detector's own errors (offset, size, score, misses, false alarms)
are kept, so its online mAP is the most that moving the latest detections can win
back: the headroom left to compensating them. It is no ceiling for a method that fuses
frames: a tracker, which smooths errors and fills misses from its tracks, can exceed it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..boxes import Boxes
from ..geometry import wrap_angle
from ..metrics.matching import devkit_rank, greedy_match

NAME = "oracle"
LABEL = "oracle (ground truth; analysis only)"  # how every table names it

TrackedTruth = tuple[Boxes, np.ndarray]  # GT boxes of one frame and their instance ids


class OracleMove(NamedTuple):
    """The moved boxes, how many matched a GT object at t0, and how many of those moved
    (their object still exists at the query time)."""

    boxes: Boxes
    matched: int
    moved: int


def oracle_move(
    boxes: Boxes, gt_from: TrackedTruth, gt_to: TrackedTruth, match_m: float = 2.0
) -> OracleMove:
    """`boxes` (detected at the time of `gt_from`) moved to the time of `gt_to`.

    A matched box is translated by its object's GT centre displacement (x, y, z), turned
    by its GT yaw change and given its GT velocity at the query time (kept where that is
    unknown); score, class, size and attribute stay. Trajectories are dropped: they were
    predicted from t0 and mean nothing once the box has moved.
    """
    from_boxes, from_id = gt_from
    to_boxes, to_id = gt_to
    out = Boxes(
        boxes.center.copy(), boxes.size, boxes.yaw.copy(), boxes.velocity.copy(), boxes.label,
        boxes.score, boxes.attribute,
    )
    if len(boxes) == 0 or len(from_boxes) == 0:
        return OracleMove(out, 0, 0)
    pi, gi = match_to_truth(boxes, from_boxes, match_m)
    ti = index_in(to_id, from_id[gi])  # where each matched object is at the query time
    alive = ti >= 0
    pi, gi, ti = pi[alive], gi[alive], ti[alive]
    out.center[pi] += to_boxes.center[ti] - from_boxes.center[gi]
    out.yaw[pi] = wrap_angle(out.yaw[pi] + to_boxes.yaw[ti] - from_boxes.yaw[gi])
    v = to_boxes.velocity[ti]
    out.velocity[pi] = np.where(np.isfinite(v), v, out.velocity[pi])
    return OracleMove(out, len(alive), len(pi))


def match_to_truth(boxes: Boxes, truth: Boxes, match_m: float = 2.0
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(box index, truth index) of one frame's devkit-greedy pairs: same class, BEV centre
    within `match_m`, by score."""
    if len(boxes) == 0 or len(truth) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # one sample: the group is the class alone
    match, _ = greedy_match(truth.center[:, :2], truth.label, boxes.center[:, :2],
                            boxes.label, devkit_rank(boxes.score), [match_m])
    pi = np.flatnonzero(match[0] >= 0)
    return pi, match[0, pi]


def index_in(ids: np.ndarray, want: np.ndarray) -> np.ndarray:
    """Index in `ids` (instance ids, unique within a frame) of each of `want`; -1 where
    absent."""
    if len(ids) == 0:
        return np.full(len(want), -1, np.int64)
    order = np.argsort(ids, kind="stable")
    pos = np.minimum(np.searchsorted(ids[order], want), len(ids) - 1)
    return np.where(ids[order][pos] == want, order[pos], -1)
