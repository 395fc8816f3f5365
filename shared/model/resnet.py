"""ResNet-50 of the project's own (torchvision is no dependency), in torchvision's layout.

The paper's image encoder is an ImageNet-trained ResNet-50. The modules here carry
torchvision's names (conv1, bn1, layer1..layer4 of Bottleneck blocks with conv1..3,
bn1..3 and downsample.0/.1), so an ImageNet state dict a user brings
(`torchvision.models.resnet50(weights=...).state_dict()`, saved with torch.save) loads
key for key into `ResNet50Backbone.body` (`load_backbone_weights`); only its
classifier (fc) has no place here. C4 (stride 16, 1024 channels) and C5 (stride 32,
2048) are fused to stride 16 at the decoder width as StreamPETR's CPFPN neck does:
1x1 laterals, C5 upsampled onto C4, one 3x3 conv.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from .backbone import ImageEncoder
from .config import ModelConfig

# keys of a torchvision ResNet-50 state dict that an encoder has no use for (the classifier)
CLASSIFIER_KEYS = ("fc.weight", "fc.bias")


class Bottleneck(nn.Module):
    """torchvision's Bottleneck (stride on the 3x3 conv, "ResNet v1.5"), 4x expansion."""

    expansion = 4

    def __init__(self, cin: int, width: int, stride: int = 1) -> None:
        super().__init__()
        cout = width * self.expansion
        self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, cout, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = (nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False),
                                         nn.BatchNorm2d(cout))
                           if stride != 1 or cin != cout else None)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        short = x if self.downsample is None else self.downsample(x)
        return self.relu(out + short)


class ResNet50(nn.Module):
    """The ResNet-50 trunk without its classifier; returns C4 and C5."""

    blocks = (3, 4, 6, 3)

    def __init__(self) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        cin = 64
        for i, (n, width) in enumerate(zip(self.blocks, (64, 128, 256, 512), strict=True)):
            stride = 1 if i == 0 else 2
            layers = [Bottleneck(cin, width, stride)]
            cin = width * Bottleneck.expansion
            layers += [Bottleneck(cin, width) for _ in range(n - 1)]
            setattr(self, f"layer{i + 1}", nn.Sequential(*layers))
        # torchvision's initialisation (batch norm: ones and zeros, PyTorch's default)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        c4 = self.layer3(self.layer2(self.layer1(x)))
        return c4, self.layer4(c4)


class ResNet50Backbone(ImageEncoder):
    """Images (B, N, 3, H, W) RGB 0..255 -> features (B, N, C, H/16, W/16) from ResNet-50."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c = cfg.embed_dims
        self.body = ResNet50()
        self.lateral4 = nn.Conv2d(1024, c, 1)
        self.lateral5 = nn.Conv2d(2048, c, 1)
        self.fuse = nn.Conv2d(c, c, 3, 1, 1)
        self.stride = 16

    def features(self, x: torch.Tensor) -> torch.Tensor:
        c4, c5 = self.body(x)
        top = F.interpolate(self.lateral5(c5), size=c4.shape[-2:], mode="nearest")
        return self.fuse(self.lateral4(c4) + top)


class BackboneWeightsError(ValueError):
    """A state dict that is not a torchvision-layout ResNet-50."""


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """A state dict saved with torch.save: bare, or under "state_dict" / "model" (the
    forms checkpoints of torchvision, timm and mmcv use)."""
    data = torch.load(Path(path), map_location="cpu", weights_only=True)
    for key in ("state_dict", "model"):
        if isinstance(data, Mapping) and isinstance(data.get(key), Mapping):
            data = data[key]
    if not isinstance(data, Mapping) or not all(isinstance(v, torch.Tensor)
                                                for v in data.values()):
        raise BackboneWeightsError(f"{path}: not a state dict of tensors")
    return dict(data)


def load_backbone_weights(backbone: nn.Module, source: str | Path | Mapping[str, torch.Tensor]
                          ) -> str:
    """Load an ImageNet ResNet-50 state dict (torchvision's key names; a "module." or
    "backbone." prefix is taken off) into a ResNet50Backbone's trunk, strictly: any key
    missing, left over (but the classifier's) or of another shape is an error. Returns a
    one-line report of what was loaded."""
    if not isinstance(backbone, ResNet50Backbone):
        raise BackboneWeightsError("backbone weights are a ResNet-50's: the model config "
                                   "needs \"backbone\": \"resnet50\"")
    state = read_state_dict(source) if isinstance(source, str | Path) else dict(source)
    for prefix in ("module.", "backbone."):
        if state and all(k.startswith(prefix) for k in state):
            state = {k[len(prefix):]: v for k, v in state.items()}
    dropped = [k for k in CLASSIFIER_KEYS if k in state]
    state = {k: v for k, v in state.items() if k not in CLASSIFIER_KEYS}
    ours = backbone.body.state_dict()
    missing = sorted(set(ours) - set(state))
    unexpected = sorted(set(state) - set(ours))
    shapes = sorted(k for k in set(ours) & set(state) if ours[k].shape != state[k].shape)
    if missing or unexpected or shapes:
        raise BackboneWeightsError(
            f"not a torchvision ResNet-50 state dict: missing {missing[:5]}"
            f"{'...' if len(missing) > 5 else ''}, unexpected {unexpected[:5]}"
            f"{'...' if len(unexpected) > 5 else ''}, other shapes {shapes[:5]}")
    backbone.body.load_state_dict(state, strict=True)
    return (f"{len(state)} tensors into the ResNet-50 trunk"
            + (f" (classifier {', '.join(dropped)} left out)" if dropped else "")
            + "; the neck starts fresh")
