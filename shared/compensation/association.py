"""Gated Hungarian association of tracks to detections, class by class."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

_INFEASIBLE = 1e9  # far above any gate: such a pair is assigned only if nothing else can be


def associate(
    track_xy: np.ndarray,
    track_label: np.ndarray,
    det_xy: np.ndarray,
    det_label: np.ndarray,
    gate_by_label: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Matched (track index, detection index) pairs, by BEV centre distance.

    Only tracks and detections of the same class are ever compared (one
    assignment problem per class present on both sides), and a pair farther
    apart than that class's gate (metres, `gate_by_label[label]`) is never
    matched. Within the gate the total distance is minimal (Hungarian, via
    scipy's `linear_sum_assignment`).
    """
    tracks_out: list[np.ndarray] = []
    dets_out: list[np.ndarray] = []
    for label in np.intersect1d(track_label, det_label):
        ti = np.flatnonzero(track_label == label)
        di = np.flatnonzero(det_label == label)
        dist = np.linalg.norm(track_xy[ti, None, :] - det_xy[None, di, :], axis=-1)
        gate = gate_by_label[label]
        cost = np.where(dist <= gate, dist, _INFEASIBLE)
        rows, cols = linear_sum_assignment(cost)
        ok = dist[rows, cols] <= gate
        tracks_out.append(ti[rows[ok]])
        dets_out.append(di[cols[ok]])
    if not tracks_out:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(tracks_out), np.concatenate(dets_out)
