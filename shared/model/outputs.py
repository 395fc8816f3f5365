"""What the model produces, in a module of its own (it imports nothing of the model): the
detector makes these, and the loss and decoding read them without importing the detector."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class DenoisingQueries:
    """The denoising queries of a training frame (shared/training/denoising.py), for its loss."""

    ref_norm: torch.Tensor  # (B, D, 3) noised centres over the range, [0, 1]
    labels: torch.Tensor  # (B, D) noised labels (what the query embeds)
    gt_index: torch.Tensor  # (B, D) index into that item's targets, -1 for padding
    valid: torch.Tensor  # (B, D) bool
    groups: int
    per_group: int

    @property
    def size(self) -> int:
        return self.groups * self.per_group


@dataclass(frozen=True)
class DenseOutput:
    """Per-cell outputs of the dense head for B items of N cameras on an h x w feature map."""

    heat: torch.Tensor  # (B, N, classes, h, w) logits of projected box centres
    depth: torch.Tensor  # (B, N, h, w) log depth (camera z, m) of the centre seen in the cell
    offset: torch.Tensor | None  # (B, N, 2, h, w) sub-cell (u, v) of that centre, in cells


@dataclass(frozen=True)
class FrameOutput:
    """Everything one frame produced; L decoder layers, B items, M matching queries.

    Matching queries are [new (num_queries) | dense proposals (num_proposals) |
    propagated (num_propagated)]; box
    codes are ego-frame (see heads.encode_boxes); `traj*` cover the queries
    `traj_index` (all of them in training, the top `traj_topk` at inference).
    """

    logits: torch.Tensor  # (L, B, M, classes)
    code: torch.Tensor  # (L, B, M, 10)
    attr: torch.Tensor  # (L, B, M, attributes)
    ref_norm: torch.Tensor  # (B, M, 3) reference points, [0, 1] over the range
    query_valid: torch.Tensor  # (B, M) False for empty memory slots
    traj: torch.Tensor  # (Lt, B, P, K, S, 2) ego-frame xy at cfg.traj_times
    traj_logits: torch.Tensor  # (Lt, B, P, K)
    traj_anchor: torch.Tensor  # (B, P, K, S, 2) intention anchors, ego frame
    traj_index: torch.Tensor  # (B, P) into the matching queries
    timestamp: torch.Tensor  # (B,) int64 us, data time of the frame
    ego_to_global: torch.Tensor  # (B, 4, 4) float64
    intrinsics: torch.Tensor  # (B, N, 3, 3) (for the dense targets)
    sensor_to_ego: torch.Tensor  # (B, N, 4, 4)
    dn: DenoisingQueries | None = None
    dn_logits: torch.Tensor | None = None  # (L, B, D, classes)
    dn_code: torch.Tensor | None = None  # (L, B, D, 10)
    dense: DenseOutput | None = None  # dense head outputs (training, or with proposals)

    def scores(self) -> torch.Tensor:
        """(B, M) best class probability of each matching query, -1 where invalid."""
        return self.logits[-1].sigmoid().amax(-1).masked_fill(~self.query_valid, -1.0)
