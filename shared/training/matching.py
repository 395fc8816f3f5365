"""Hungarian matching of queries to ground truth, on a vectorised cost matrix.

Cost = focal classification cost (as the focal loss would change by calling the
pair a match) + weighted L1 between box codes, velocity excluded (PETR: an
unobservable-at-first quantity should not decide who matches whom). The weights and
focal parameters are the training recipe's (RecipeConfig: match_cls, match_box,
focal_alpha, focal_gamma, code_weights), passed in by LASPCriterion.
"""

from __future__ import annotations

import torch

from .assignment import solve_assignment

INVALID_COST = 1e6


def focal_cost(logits: torch.Tensor, labels: torch.Tensor, alpha: float, gamma: float
               ) -> torch.Tensor:
    """(Q, C) logits, (N,) labels -> (Q, N) cost of calling query q an object of label n."""
    p = logits.sigmoid()
    eps = 1e-8
    neg = (1 - alpha) * p.pow(gamma) * -(1 - p + eps).log()
    pos = alpha * (1 - p).pow(gamma) * -(p + eps).log()
    return (pos - neg)[:, labels]


def box_cost(pred_code: torch.Tensor, gt_code: torch.Tensor, weights: torch.Tensor
             ) -> torch.Tensor:
    """Weighted L1 (Q, N) between box codes (Q, D) and (N, D)."""
    return torch.cdist(pred_code * weights, gt_code * weights, p=1)


@torch.no_grad()
def hungarian_match(
    logits: torch.Tensor,
    pred_code: torch.Tensor,
    gt_labels: torch.Tensor,
    gt_code: torch.Tensor,
    code_weights: torch.Tensor,
    w_cls: float,
    w_box: float,
    alpha: float = 0.25,
    gamma: float = 2.0,
    valid: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Optimal one-to-one assignment: (query indices, gt indices), each (min(Q_valid, N),).

    Only the first 8 code entries (centre, size, yaw) enter the box cost; queries
    with valid False are never matched.
    """
    dev = logits.device
    if len(gt_labels) == 0 or logits.shape[0] == 0:
        empty = torch.zeros(0, dtype=torch.long, device=dev)
        return empty, empty
    cost = w_cls * focal_cost(logits.float(), gt_labels, alpha, gamma)
    cost = cost + w_box * box_cost(pred_code[:, :8].float(), gt_code[:, :8].float(),
                                   code_weights[:8])
    if valid is not None:
        cost = cost.masked_fill(~valid[:, None], INVALID_COST)
    cost = torch.nan_to_num(cost, nan=INVALID_COST, posinf=INVALID_COST)
    rows, cols = solve_assignment(cost.cpu().numpy())
    rows_t = torch.as_tensor(rows, dtype=torch.long, device=dev)
    cols_t = torch.as_tensor(cols, dtype=torch.long, device=dev)
    if valid is not None:
        keep = valid[rows_t]
        rows_t, cols_t = rows_t[keep], cols_t[keep]
    return rows_t, cols_t
