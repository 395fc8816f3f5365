"""Positions for attention: PETR's 3D frustum embedding of image features, sinusoidal codes.

Image features get *where in the ego frame* each pixel could be seen (points at
several depths along its ray, through the camera's intrinsics and extrinsics),
so queries with 3D reference points can attend to all cameras without any
projection step; the same range normalisation serves query positions.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .config import ModelConfig


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    x = x.clamp(0.0, 1.0)
    return torch.log(x.clamp(min=eps) / (1 - x).clamp(min=eps))


def normalize_points(p: torch.Tensor, pc_range: tuple[float, ...]) -> torch.Tensor:
    """Ego-frame points (..., 3) in metres -> [0, 1] over the detection range (not clamped)."""
    lo = p.new_tensor(pc_range[:3])
    hi = p.new_tensor(pc_range[3:])
    return (p - lo) / (hi - lo)


def denormalize_points(u: torch.Tensor, pc_range: tuple[float, ...]) -> torch.Tensor:
    lo = u.new_tensor(pc_range[:3])
    hi = u.new_tensor(pc_range[3:])
    return u * (hi - lo) + lo


def sine_embed(x: torch.Tensor, num_feats: int, temperature: float = 10000.0) -> torch.Tensor:
    """Sinusoidal code of coordinates in [0, 1]: (..., d) -> (..., d * num_feats)."""
    half = num_feats // 2
    dim_t = temperature ** (torch.arange(half, device=x.device, dtype=x.dtype) / half)
    ang = x[..., None] * (2 * math.pi) / dim_t  # (..., d, half)
    return torch.cat([ang.sin(), ang.cos()], dim=-1).flatten(-2)


def lid_depths(bins: int, d_min: float, d_max: float) -> torch.Tensor:
    """Linear-increasing depth bins (PETR): denser near the camera, where boxes are small."""
    i = torch.arange(bins, dtype=torch.float32)
    return d_min + (d_max - d_min) * i * (i + 1) / (bins * (bins + 1))


def frustum_points(
    intrinsics: torch.Tensor,
    sensor_to_ego: torch.Tensor,
    feat_hw: tuple[int, int],
    stride: int,
    depths: torch.Tensor,
    offset: float = 0.0,
) -> torch.Tensor:
    """Ego-frame points (B, N, H, W, D, 3) along the ray of each feature cell, at each depth.

    Cell (i, j) of a stride-s map of stride-2 3x3 convs is centred on input pixel
    (s*j + offset, s*i + offset), offset 0 (a k x k average of such cells: stride k*s,
    offset s*(k-1)/2); intrinsics are those of the network input image (after any resize).
    """
    h, w = feat_hw
    dev, dt = intrinsics.device, intrinsics.dtype
    v, u = torch.meshgrid(
        torch.arange(h, device=dev, dtype=dt) * stride + offset,
        torch.arange(w, device=dev, dtype=dt) * stride + offset,
        indexing="ij",
    )
    pix = torch.stack([u, v, torch.ones_like(u)], dim=-1)  # (H, W, 3)
    rays = torch.einsum("bnij,hwj->bnhwi", torch.linalg.inv(intrinsics), pix)
    cam = rays[..., None, :] * depths.to(dev, dt).view(-1, 1)  # (B, N, H, W, D, 3)
    rot = sensor_to_ego[..., :3, :3]
    trans = sensor_to_ego[..., :3, 3]
    return torch.einsum("bnij,bnhwdj->bnhwdi", rot, cam) + trans[:, :, None, None, None, :]


class PositionEmbedding3D(nn.Module):
    """PETR 3D PE: frustum points normalised to the range, through an MLP, per feature cell."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.pc_range = cfg.pc_range
        self.stride = cfg.stride
        self.register_buffer(
            "depths", lid_depths(cfg.depth_bins, cfg.depth_min, cfg.depth_max), persistent=False
        )
        c = cfg.embed_dims
        self.mlp = nn.Sequential(
            nn.Linear(3 * cfg.depth_bins, 2 * c), nn.ReLU(inplace=True), nn.Linear(2 * c, c)
        )

    def forward(
        self, intrinsics: torch.Tensor, sensor_to_ego: torch.Tensor, feat_hw: tuple[int, int],
        pool: int = 1,
    ) -> torch.Tensor:
        """(B, N, 3, 3), (B, N, 4, 4) -> embeddings (B, N, H, W, C) of a feature map whose
        cells average `pool` x `pool` cells of the backbone's."""
        pts = frustum_points(intrinsics, sensor_to_ego, feat_hw, self.stride * pool, self.depths,
                             self.stride * (pool - 1) / 2)
        u = inverse_sigmoid(normalize_points(pts, self.pc_range))  # outside range -> clamped
        return self.mlp(u.flatten(-2))


class QueryPositionEmbedding(nn.Module):
    """Query positions from normalised 3D reference points (PETR's query_embedding)."""

    def __init__(self, embed_dims: int) -> None:
        super().__init__()
        self.feats = embed_dims // 2
        self.mlp = nn.Sequential(
            nn.Linear(3 * self.feats, embed_dims), nn.ReLU(inplace=True),
            nn.Linear(embed_dims, embed_dims),
        )

    def forward(self, ref_norm: torch.Tensor) -> torch.Tensor:
        return self.mlp(sine_embed(ref_norm, self.feats))
