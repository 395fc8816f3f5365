"""Trajectory following: move each box along its most probable predicted mode.

The detector (LASP's predictive head) gives per box M modes of S future global
x, y waypoints at `traj_times` seconds after t0. For a query τ = t_q − t0 > 0
the box is placed on the chosen mode's polyline, linear in time between
waypoints, with the box's own centre prepended at τ = 0; beyond the last step
the last segment is extrapolated at its own velocity.

Everything that depends only on the result (mode choice, segments, headings)
is computed in `update`, so `predict` is one `searchsorted` on S+1 times and a
few gathers over N boxes.
"""

from __future__ import annotations

import numpy as np

from ..boxes import Boxes
from .base import LatestResultCompensator, moved

_MIN_STEP_S = 1e-6  # waypoints at τ <= this are dropped: the box centre is the τ = 0 point
# A path heading needs a chord longer than the waypoints' own noise. The LASP model's
# waypoints scatter by about half a metre around a standing object (minADE 1.35 m,
# centre jitter ~0.5 m); with a 0.1 m threshold every parked car took the direction of
# that scatter as its yaw, and the trajectory rows' mAOE was 1.2 rad against 0.57 for
# the detector's own yaw (./dev bench). 1 m is two jitters: what a pedestrian walks in
# 0.7 s, a car at 8 m/s in an eighth of a second.
MIN_DISPLACEMENT_M = 1.0


class TrajectoryCompensator(LatestResultCompensator):
    """Most-probable-mode interpolation; constant velocity for boxes without one.

    Yaw follows the path: the direction of the segment being interpolated,
    measured as the chord from the latest earlier waypoint at least
    `min_displacement_m` away (for ordinary segments that is the segment
    itself). When the object has not moved that far yet — a parked car with
    jittery waypoints, a pedestrian just starting — the detected yaw is kept,
    and once a heading is known, a stopping object keeps its last one. The
    path yaw assumes forward motion (a reversing vehicle is turned round,
    while a detector's flipped heading is corrected).

    Velocity is the path derivative of that segment. z, size, class, score and
    attribute are kept. A box falls back to constant velocity (detected
    velocity, detected yaw) when the result has no trajectories or its chosen
    mode has non-finite waypoints or probabilities.

    τ <= 0 (a query at or before the data time) is answered by constant
    velocity, so τ = 0 gives the detections themselves.
    """

    name = "trajectory"

    def __init__(self, min_displacement_m: float = MIN_DISPLACEMENT_M) -> None:
        if min_displacement_m < 0:
            raise ValueError("min_displacement_m must be >= 0")
        self.min_displacement_m = float(min_displacement_m)
        super().__init__()

    def reset(self) -> None:
        super().reset()
        self._valid = np.zeros(0, bool)

    def _prepare(self, boxes: Boxes) -> None:
        n = len(boxes)
        self._valid = np.zeros(n, bool)
        if boxes.traj is None or n == 0:
            return
        times = np.asarray(boxes.traj_times, dtype=np.float64)
        keep = times > _MIN_STEP_S
        times = times[keep]
        if times.size == 0:
            return
        if np.any(np.diff(times) <= 0) or not np.all(np.isfinite(times)):
            raise ValueError("Boxes.traj_times must be finite and strictly increasing")
        prob = np.where(np.isfinite(boxes.traj_prob), boxes.traj_prob, -np.inf)
        best = np.argmax(prob, axis=1) if prob.shape[1] else np.zeros(n, np.int64)
        chosen = boxes.traj[np.arange(n), best][:, keep]  # (N, S, 2)
        valid = np.isfinite(prob).any(axis=1) & np.isfinite(chosen).all(axis=(1, 2))
        pts = np.concatenate([boxes.center[:, None, :2], chosen], axis=1)  # (N, S+1, 2)
        pts[~valid] = 0.0  # unused, kept finite so nothing warns

        self._t = np.concatenate([[0.0], times])  # (S+1,)
        self._dt = np.diff(self._t)  # (S,)
        self._pts = pts
        self._seg = np.diff(pts, axis=1)  # (N, S, 2)
        self._seg_vel = self._seg / self._dt[None, :, None]
        self._seg_yaw = self._path_yaw(pts, boxes.yaw)
        self._valid = valid

    def _path_yaw(self, pts: np.ndarray, detected_yaw: np.ndarray) -> np.ndarray:
        """(N, S) heading per segment: chord to the segment's end from the
        latest earlier waypoint far enough away; else the previous heading
        (the detected yaw before the first)."""
        n, s1, _ = pts.shape
        ends = pts[:, 1:, None, :]  # (N, S, 1, 2)
        starts = pts[:, None, :-1, :]  # (N, 1, S, 2)
        dist = np.linalg.norm(ends - starts, axis=-1)  # (N, S end k, S start m)
        m_idx = np.arange(s1 - 1)
        allowed = (m_idx[None, :] <= m_idx[:, None])[None] & (dist >= self.min_displacement_m)
        latest = np.where(allowed, m_idx[None, None, :], -1).max(axis=2)  # (N, S)
        found = latest >= 0
        start = np.take_along_axis(pts[:, :-1], np.maximum(latest, 0)[..., None], axis=1)
        chord = pts[:, 1:] - start
        chord_yaw = np.arctan2(chord[..., 1], chord[..., 0])
        # Forward fill over segments (S is small; vectorised over boxes).
        yaw = np.empty((n, s1 - 1))
        prev = np.asarray(detected_yaw, dtype=np.float64)
        for k in range(s1 - 1):
            prev = np.where(found[:, k], chord_yaw[:, k], prev)
            yaw[:, k] = prev
        return yaw

    def _answer(self, boxes: Boxes, tau: float) -> Boxes:
        xy = boxes.center[:, :2] + boxes.velocity * tau
        yaw = boxes.yaw
        velocity = boxes.velocity
        if tau > 0 and self._valid.any():
            k = int(np.clip(np.searchsorted(self._t, tau, side="right") - 1, 0, len(self._dt) - 1))
            u = (tau - self._t[k]) / self._dt[k]  # > 1 beyond the horizon: extrapolate
            valid = self._valid
            xy = np.where(valid[:, None], self._pts[:, k] + u * self._seg[:, k], xy)
            yaw = np.where(valid, self._seg_yaw[:, k], yaw)
            velocity = np.where(valid[:, None], self._seg_vel[:, k], velocity)
        return moved(boxes, xy, yaw, velocity, tau)
