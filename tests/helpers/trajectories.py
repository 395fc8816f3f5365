"""minADE / minFDE worked out by hand, loop by loop, as the nuScenes prediction challenge
defines them: a reference for tests of the vectorised metric and of what reports it."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from lasp.shared.boxes import Boxes


def min_ade_fde_by_hand(gt: Sequence[Boxes], pred: Sequence[Boxes],
                        dist_th: float = 2.0) -> tuple[float, float, int]:
    """(minADE, minFDE, boxes scored) over the true positives of every sample.

    Matching, the devkit's: predictions by score (descending; ties: the later box first),
    each takes the nearest GT of its class not yet taken, if nearer than `dist_th` in BEV.
    Per matched box with at least one known GT future step: the ADE of a mode is its mean
    L2 over the known steps, its FDE the L2 at the last known step; the box's minADE and
    minFDE are the smallest over all its modes. The GT future is gt.traj[:, 0], at the
    prediction's own step times (the caller's to ensure).
    """
    ades: list[float] = []
    fdes: list[float] = []
    for g, p in zip(gt, pred, strict=True):
        if len(g) == 0 or len(p) == 0:
            continue
        taken: set[int] = set()
        for j in sorted(range(len(p)), key=lambda j: (-p.score[j], -j)):
            best, best_d = -1, dist_th
            for i in range(len(g)):
                if i in taken or g.label[i] != p.label[j]:
                    continue
                d = float(np.hypot(*(g.center[i, :2] - p.center[j, :2])))
                if d < best_d:
                    best, best_d = i, d
            if best < 0:
                continue
            taken.add(best)
            future = g.traj[best, 0]
            known = [s for s in range(len(future)) if np.isfinite(future[s]).all()]
            if not known:
                continue
            per_mode = [[float(np.hypot(*(p.traj[j, m, s] - future[s]))) for s in known]
                        for m in range(p.traj.shape[1])]
            ades.append(min(sum(e) / len(e) for e in per_mode))
            fdes.append(min(e[-1] for e in per_mode))
    n = len(ades)
    return (sum(ades) / n if n else float("nan"), sum(fdes) / n if n else float("nan"), n)
