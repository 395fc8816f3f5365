"""The image encoder a ModelConfig names (`backbone`): the small ResNet-style one of
backbone.py, or the ResNet-50 of resnet.py (in a module of its own: resnet.py builds on
backbone.py's ImageEncoder)."""

from __future__ import annotations

from .backbone import Backbone, ImageEncoder
from .config import ModelConfig
from .resnet import ResNet50Backbone


def make_backbone(cfg: ModelConfig) -> ImageEncoder:
    """The image encoder `cfg.backbone` names: "small" or "resnet50"."""
    if cfg.backbone == "resnet50":
        return ResNet50Backbone(cfg)
    return Backbone(cfg)
