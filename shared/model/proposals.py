"""Dense proposals: the dense head's heatmap peaks, lifted to 3D, as query seeds.

Learned reference points must each find their object through many steps of
matching; a peak of the centre heatmap with its depth and sub-cell offset is
already a 3D guess of where an object is, so a query started there only has to
refine it (as the denoising queries do). This is what makes a DETR-style
decoder localise on a CPU budget. Peaks are picked without gradient; the dense
losses train the heatmap, depth and offset directly.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import ModelConfig
from .outputs import DenseOutput
from .position import normalize_points


def select_peaks(heat: torch.Tensor, k: int) -> tuple[torch.Tensor, ...]:
    """Top-k local maxima (3x3) of the best-class heatmap over all cameras of each item.

    heat (B, N, C, h, w) logits -> camera, row, column, label, score, each (B, k).
    """
    b, n, _, h, w = heat.shape
    prob = heat.detach().sigmoid()
    score, label = prob.max(2)  # (B, N, h, w)
    flat = score.flatten(0, 1)[:, None]
    is_peak = flat == F.max_pool2d(flat, 3, 1, 1)
    score = torch.where(is_peak[:, 0].view(b, n, h, w), score, torch.zeros_like(score))
    k = min(k, n * h * w)
    top, idx = score.flatten(1).topk(k, dim=1)
    cam, rest = idx // (h * w), idx % (h * w)
    row, col = rest // w, rest % w
    return cam, row, col, label.flatten(1).gather(1, idx), top


def lift_cells(
    cam: torch.Tensor, row: torch.Tensor, col: torch.Tensor, dense: DenseOutput,
    intrinsics: torch.Tensor, sensor_to_ego: torch.Tensor, stride: int,
) -> torch.Tensor:
    """Ego-frame 3D points (B, k, 3) of cells (B, k): pixel (+ offset) back-projected to depth.

    Cell (i, j) is centred on pixel (stride*j, stride*i) (as in the 3D PE and the
    dense targets); depth is the camera-z of the centre, as the targets define it.
    """
    bi = torch.arange(cam.shape[0], device=cam.device)[:, None].expand_as(cam)
    z = dense.depth.detach()[bi, cam, row, col].exp()
    u, v = col.to(z.dtype), row.to(z.dtype)
    if dense.offset is not None:
        off = dense.offset.detach()[bi, cam, :, row, col]  # (B, k, 2)
        u, v = u + off[..., 0], v + off[..., 1]
    pix = torch.stack([u * stride, v * stride, torch.ones_like(u)], -1)  # (B, k, 3)
    k_inv = torch.linalg.inv(intrinsics)[bi, cam]  # (B, k, 3, 3)
    point_cam = (k_inv @ pix[..., None])[..., 0] * z[..., None]
    ext = sensor_to_ego[bi, cam]
    return (ext[..., :3, :3] @ point_cam[..., None])[..., 0] + ext[..., :3, 3]


class ProposalQueries(nn.Module):
    """Query content and normalised reference points from the top dense peaks of a frame."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c = cfg.embed_dims
        self.k = cfg.num_proposals
        self.stride = cfg.stride
        self.pc_range = cfg.pc_range
        self.content = nn.Linear(c, c)
        self.label = nn.Embedding(cfg.num_classes, c)

    def forward(
        self, feats: torch.Tensor, dense: DenseOutput, intrinsics: torch.Tensor,
        sensor_to_ego: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """feats (B, N, C, h, w) -> content (B, k, C), reference points in [0, 1] (B, k, 3)."""
        cam, row, col, label, _ = select_peaks(dense.heat, self.k)
        bi = torch.arange(cam.shape[0], device=cam.device)[:, None].expand_as(cam)
        feat = feats.permute(0, 1, 3, 4, 2)[bi, cam, row, col]  # (B, k, C)
        points = lift_cells(cam, row, col, dense, intrinsics, sensor_to_ego, self.stride)
        ref = normalize_points(points, self.pc_range).clamp(0.0, 1.0)
        return self.content(feat) + self.label(label), ref
