"""Optimal one-to-one assignment of a cost matrix: scipy's where it is installed, else ours.

Training needs it every step (query-to-object matching). A GPU machine without package
access (`deploy/train/gpu.sh`) has torch and numpy but perhaps no scipy, so a numpy
shortest-augmenting-path solver (Kuhn-Munkres with potentials, O(n^2 m), vectorised
over columns) stands in; both give an assignment of the same minimal total cost.
"""

from __future__ import annotations

import numpy as np

try:  # the reference implementation, when present
    from scipy.optimize import linear_sum_assignment as _scipy_lsa
except ImportError:  # pragma: no cover - exercised by the gpu.sh test's blocked imports
    _scipy_lsa = None


def solve_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of a minimal-cost matching of min(n, m) pairs, rows ascending."""
    cost = np.asarray(cost, np.float64)
    if cost.ndim != 2:
        raise ValueError(f"cost must be 2-D, got shape {cost.shape}")
    if _scipy_lsa is not None:
        rows, cols = _scipy_lsa(cost)
        return np.asarray(rows, np.int64), np.asarray(cols, np.int64)
    return assignment_numpy(cost)


def assignment_numpy(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The numpy solver (public so that a test can hold it against scipy's)."""
    cost = np.asarray(cost, np.float64)
    if cost.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    transposed = cost.shape[0] > cost.shape[1]
    a = cost.T if transposed else cost  # n <= m: every row gets a column
    n, m = a.shape
    u = np.zeros(n + 1)
    v = np.zeros(m + 1)
    owner = np.zeros(m + 1, np.int64)  # owner[j]: 1-based row holding column j (0: free)
    way = np.zeros(m + 1, np.int64)
    for i in range(1, n + 1):
        owner[0] = i
        j0 = 0
        minv = np.full(m + 1, np.inf)
        used = np.zeros(m + 1, bool)
        while True:
            used[j0] = True
            i0 = owner[j0]
            free = ~used
            free[0] = False
            cur = a[i0 - 1] - u[i0] - v[1:]
            better = free[1:] & (cur < minv[1:])
            minv[1:][better] = cur[better]
            way[1:][better] = j0
            masked = np.where(free, minv, np.inf)
            j1 = int(np.argmin(masked))
            delta = masked[j1]
            u[owner[used]] += delta
            v[used] -= delta
            minv[free] -= delta
            j0 = j1
            if owner[j0] == 0:
                break
        while j0:  # flip the augmenting path
            j1 = way[j0]
            owner[j0] = owner[j1]
            j0 = j1
    cols = np.nonzero(owner[1:])[0]
    rows = owner[1:][cols] - 1
    if transposed:
        rows, cols = cols, rows
    order = np.argsort(rows)
    return rows[order].astype(np.int64), cols[order].astype(np.int64)
