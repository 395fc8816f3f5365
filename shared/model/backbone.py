"""A small ResNet-style image encoder (no torchvision), run on all cameras of a batch at once.

Stride 16 single-scale output projected to the decoder width, as StreamPETR's
P4 feature: enough resolution for 3D queries at CPU cost.
"""

from __future__ import annotations

import torch
from torch import nn

from .config import ModelConfig

# ImageNet statistics, RGB, for 0..255 inputs
PIXEL_MEAN = (123.675, 116.28, 103.53)
PIXEL_STD = (58.395, 57.12, 57.375)


def conv_bn(
    cin: int, cout: int, stride: int = 1, kernel: int = 3, relu: bool = True
) -> nn.Sequential:
    layers: list[nn.Module] = [
        nn.Conv2d(cin, cout, kernel, stride, kernel // 2, bias=False),
        nn.BatchNorm2d(cout),
    ]
    if relu:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convs and a (projected where shapes change) shortcut."""

    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.body = nn.Sequential(conv_bn(cin, cout, stride), conv_bn(cout, cout, relu=False))
        self.short = (
            nn.Identity() if cin == cout and stride == 1
            else conv_bn(cin, cout, stride, kernel=1, relu=False)
        )
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.body(x) + self.short(x))


class ImageEncoder(nn.Module):
    """What every image encoder shares: ImageNet normalisation of 0..255 RGB, the
    channels-last layout, and batch norm that can be frozen at its running statistics.
    A subclass sets `self.stride` and implements `features` (B*N, 3, H, W) -> (B*N, C, h, w).
    """

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor(PIXEL_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("inv_std", 1.0 / torch.tensor(PIXEL_STD).view(1, 3, 1, 1),
                             persistent=False)
        self.channels_last = True  # False only to measure against the plain layout
        self.frozen_bn = False  # see freeze_batch_norm

    def freeze_batch_norm(self) -> None:
        """Batch norm as the fixed affine of its running statistics from now on (training
        too): a stage that starts from trained weights saves the statistics' forward and
        backward work (a tenth of a step) and no longer sees 6-image batch statistics."""
        self.frozen_bn = True
        for m in self.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.requires_grad_(False)
        self.train(self.training)

    def train(self, mode: bool = True) -> ImageEncoder:
        super().train(mode)
        if self.frozen_bn:
            for m in self.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.eval()
        return self

    def features(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b, n = images.shape[:2]
        x = images.flatten(0, 1)
        if self.channels_last:  # the layout oneDNN's fast (AMX / AVX-512) conv kernels use
            x = x.contiguous(memory_format=torch.channels_last)  # moved as bytes, not floats
        x = (x.float() - self.mean) * self.inv_std
        x = self.features(x)
        return x.view(b, n, *x.shape[1:])


class Backbone(ImageEncoder):
    """Images (B, N, 3, H, W) RGB 0..255 -> features (B, N, C, H/16, W/16)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c = cfg.stem_channels
        self.stem = nn.Sequential(conv_bn(3, c // 2, 2), conv_bn(c // 2, c, 2))
        stages, cin = [], c
        for cout, blocks, stride in zip(
            cfg.stage_channels, cfg.stage_blocks, cfg.stage_strides, strict=True
        ):
            layers = [BasicBlock(cin, cout, stride)]
            layers += [BasicBlock(cout, cout, 1) for _ in range(blocks - 1)]
            stages.append(nn.Sequential(*layers))
            cin = cout
        self.stages = nn.Sequential(*stages)
        self.neck = nn.Conv2d(cin, cfg.embed_dims, 1)
        self.stride = cfg.stride

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return self.neck(self.stages(self.stem(x)))


def pooled_tokens(feats: torch.Tensor, pool: int) -> torch.Tensor:
    """(B, N, C, h, w) -> (B, N, C, ceil(h/pool), ceil(w/pool)): k x k averages of feature
    cells, the keys of a cheaper cross-attention (a partial edge window averages the cells
    it holds). pool 1 returns the features as they are."""
    if pool == 1:
        return feats
    b, n = feats.shape[:2]
    out = torch.nn.functional.avg_pool2d(feats.flatten(0, 1), pool, ceil_mode=True)
    return out.unflatten(0, (b, n))
