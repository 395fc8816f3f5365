"""Greedy BEV centre-distance matching, exactly as the nuScenes devkit, without a loop over boxes.

The devkit walks the predictions one by one in score order and gives each the
closest ground-truth box of its sample and class not taken yet; a match counts if
that distance is below the threshold. The result is a sequence of greedy
choices, but two predictions can only influence each other through ground truth
they could both take. So:

1. only pairs closer than the largest threshold can ever match (the closest
   untaken GT is either below the threshold or the prediction is a false positive);
2. predictions and GT form a bipartite graph of those pairs; its connected
   components are independent, so all components are processed at once;
3. inside a component, predictions are handled in score order: step k handles the
   k-th prediction of every component at the same time (vectorised), for all
   thresholds at the same time.

The number of Python steps is the largest number of predictions sharing one
connected cluster of ground truth (a handful in practice), not the number of boxes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

_PAIR_CHUNK = 2_000_000  # pairs evaluated at once when looking for candidates


def _candidate_pairs(
    gt_xy: np.ndarray, gt_lo: np.ndarray, gt_count: np.ndarray, pred_xy: np.ndarray, max_th: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All (pred, sorted-GT position, distance) with distance < max_th, in chunks of pairs."""
    ps, gs, ds = [], [], []
    n_pred = len(pred_xy)
    csum = np.cumsum(gt_count)
    start = 0
    while start < n_pred:
        base = csum[start - 1] if start else 0
        stop = int(np.searchsorted(csum, base + _PAIR_CHUNK, side="right"))
        stop = min(max(stop, start + 1), n_pred)
        counts = gt_count[start:stop]
        total = int(counts.sum())
        if total:
            p = np.repeat(np.arange(start, stop), counts)
            first = np.cumsum(counts) - counts
            g = gt_lo[p] + (np.arange(total) - np.repeat(first, counts))
            # Same arithmetic as the devkit's center_distance: norm(pred[:2] - gt[:2]).
            dx = pred_xy[p, 0] - gt_xy[g, 0]
            dy = pred_xy[p, 1] - gt_xy[g, 1]
            d = np.sqrt(dx * dx + dy * dy)
            keep = d < max_th
            ps.append(p[keep])
            gs.append(g[keep])
            ds.append(d[keep])
        start = stop
    if not ps:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(ps), np.concatenate(gs), np.concatenate(ds)


def greedy_match(
    gt_xy: np.ndarray,
    gt_group: np.ndarray,
    pred_xy: np.ndarray,
    pred_group: np.ndarray,
    pred_rank: np.ndarray,
    thresholds: Sequence[float],
) -> tuple[np.ndarray, np.ndarray]:
    """Devkit greedy matching for several thresholds at once.

    gt_xy (G, 2), gt_group (G,): BEV centres and a group key (sample x class) of the GT;
        within a group, a lower array index wins an exact distance tie (the devkit's
        order of boxes in a sample).
    pred_xy (P, 2), pred_group (P,): the same for predictions.
    pred_rank (P,): processing order, 0 first (the devkit: score descending, ties by
        position descending; see `devkit_rank`).
    Returns (match, dist): match (T, P) is the index of the GT matched to each
    prediction at each threshold or -1; dist (T, P) the centre distance of the match
    (NaN where unmatched).
    """
    ths = np.asarray(thresholds, dtype=np.float64)
    n_t, n_pred = len(ths), len(pred_xy)
    match = np.full((n_t, n_pred), -1, dtype=np.int64)
    dist = np.full((n_t, n_pred), np.nan)
    if n_pred == 0 or len(gt_xy) == 0:
        return match, dist

    gperm = np.argsort(gt_group, kind="stable")
    sgroup = gt_group[gperm]
    sxy = gt_xy[gperm]
    lo = np.searchsorted(sgroup, pred_group, side="left")
    hi = np.searchsorted(sgroup, pred_group, side="right")
    cp, cg, cd = _candidate_pairs(sxy, lo, hi - lo, pred_xy, float(ths.max()))
    if len(cp) == 0:
        return match, dist

    # Candidates of one prediction contiguous, predictions by rank, then distance, then GT order.
    order = np.lexsort((cg, cd, pred_rank[cp]))
    cp, cg, cd = cp[order], cg[order], cd[order]
    new = np.r_[True, cp[1:] != cp[:-1]]
    seg_start = np.flatnonzero(new)
    seg_len = np.diff(np.r_[seg_start, len(cp)])
    seg_pred = cp[seg_start]  # in rank order

    # Independent clusters: connected components of the pred-GT candidate graph.
    n_gt = len(gt_xy)
    graph = coo_matrix(
        (np.ones(len(cp), dtype=np.int8), (cp, n_pred + cg)), shape=(n_pred + n_gt,) * 2
    )
    _, comp = connected_components(graph, directed=False)
    seg_comp = comp[seg_pred]
    by_comp = np.lexsort((np.arange(len(seg_pred)), seg_comp))  # stable: keeps rank order
    sc = seg_comp[by_comp]
    comp_first = np.r_[True, sc[1:] != sc[:-1]]
    first_pos = np.maximum.accumulate(np.where(comp_first, np.arange(len(sc)), 0))
    local_rank = np.empty(len(sc), dtype=np.int64)
    local_rank[by_comp] = np.arange(len(sc)) - first_pos

    step_order = np.argsort(local_rank, kind="stable")
    step_bounds = np.r_[0, np.cumsum(np.bincount(local_rank))]
    taken = np.zeros((n_t, n_gt), dtype=bool)
    big = np.iinfo(np.int64).max
    for k in range(len(step_bounds) - 1):
        segs = step_order[step_bounds[k]:step_bounds[k + 1]]
        s, ln = seg_start[segs], seg_len[segs]
        first = np.cumsum(ln) - ln
        off = np.arange(int(ln.sum())) - np.repeat(first, ln)
        ci = np.repeat(s, ln) + off
        g = cg[ci]
        ok = (cd[ci][None, :] < ths[:, None]) & ~taken[:, g]
        pos = np.minimum.reduceat(np.where(ok, off[None, :], big), first, axis=1)
        tt, aa = np.nonzero(pos != big)
        chosen = s[aa] + pos[tt, aa]
        taken[tt, cg[chosen]] = True
        match[tt, seg_pred[segs[aa]]] = gperm[cg[chosen]]
        dist[tt, seg_pred[segs[aa]]] = cd[chosen]
    return match, dist


def devkit_rank(score: np.ndarray) -> np.ndarray:
    """Processing rank of predictions given in the devkit's enumeration order.

    The devkit sorts `(score, index)` pairs ascending and reverses the list: scores
    descending, equal scores by position descending (the later box first).
    """
    order = np.lexsort((np.arange(len(score)), score))[::-1]
    rank = np.empty(len(score), dtype=np.int64)
    rank[order] = np.arange(len(score))
    return rank
