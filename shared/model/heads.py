"""Per-layer prediction heads (class, box, velocity, attribute) and the auxiliary dense head.

The box code is (x, y, z, log w, log l, log h, sin yaw, cos yaw, vx, vy) in the
ego frame, metres: log sizes and sin/cos keep the regression smooth (no wrap at
±π, no negative sizes). Centres are predicted as offsets from each query's
reference point in inverse-sigmoid space, so a query stays near its anchor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from .config import ModelConfig
from .position import denormalize_points, inverse_sigmoid

PRIOR_BIAS = -math.log((1 - 0.01) / 0.01)  # focal-loss prior: start at p = 0.01


def mlp(cin: int, hidden: int, cout: int, layers: int = 2) -> nn.Sequential:
    mods: list[nn.Module] = []
    for i in range(layers - 1):
        mods += [nn.Linear(cin if i == 0 else hidden, hidden), nn.ReLU(inplace=True)]
    mods.append(nn.Linear(hidden if layers > 1 else cin, cout))
    return nn.Sequential(*mods)


def encode_boxes(
    center: torch.Tensor, size: torch.Tensor, yaw: torch.Tensor, velocity: torch.Tensor
) -> torch.Tensor:
    """Box code (..., 10) from ego-frame centre (..., 3), size w,l,h (..., 3), yaw, velocity."""
    return torch.cat(
        [center, size.clamp(min=1e-3).log(), yaw.sin()[..., None], yaw.cos()[..., None], velocity],
        dim=-1,
    )


@dataclass(frozen=True)
class DecodedBoxes:
    center: torch.Tensor  # (..., 3) m, ego frame
    size: torch.Tensor  # (..., 3) w, l, h
    yaw: torch.Tensor  # (...)
    velocity: torch.Tensor  # (..., 2)


def decode_code(code: torch.Tensor) -> DecodedBoxes:
    return DecodedBoxes(
        center=code[..., :3], size=code[..., 3:6].exp(),
        yaw=torch.atan2(code[..., 6], code[..., 7]), velocity=code[..., 8:10],
    )


class DetectionHead(nn.Module):
    """One decoder layer's heads: logits (…, classes), box code (…, 10), attribute logits."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c = cfg.embed_dims
        self.pc_range = cfg.pc_range
        self.cls = mlp(c, c, cfg.num_classes)
        self.reg = mlp(c, c, 10, layers=3)
        self.attr = mlp(c, c, cfg.num_attributes)
        nn.init.constant_(self.cls[-1].bias, PRIOR_BIAS)

    def forward(
        self, x: torch.Tensor, ref_norm: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        raw = self.reg(x)
        centre = denormalize_points(
            (inverse_sigmoid(ref_norm) + raw[..., :3]).sigmoid(), self.pc_range
        )
        code = torch.cat([centre, raw[..., 3:]], dim=-1)
        return self.cls(x), code, self.attr(x)


class DenseHead(nn.Module):
    """Auxiliary per-pixel outputs: a class heatmap of projected box centres and log depth.

    Only used for training: it gives the image encoder a direct, dense signal
    (where objects are, how far) long before the sparse decoder matches anything.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c = cfg.embed_dims
        self.body = nn.Sequential(nn.Conv2d(c, c, 3, padding=1), nn.ReLU(inplace=True))
        self.heat = nn.Conv2d(c, cfg.num_classes, 1)
        self.depth = nn.Conv2d(c, 1, 1)
        nn.init.constant_(self.heat.bias, PRIOR_BIAS)

    def forward(self, feats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, C, H, W) -> heatmap logits (B, N, classes, H, W), log depth (B, N, H, W)."""
        b, n = feats.shape[:2]
        h = self.body(feats.flatten(0, 1))
        heat = self.heat(h)
        depth = self.depth(h)
        return heat.view(b, n, *heat.shape[1:]), depth.view(b, n, *depth.shape[2:])
