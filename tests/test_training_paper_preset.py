"""The paper's recipe (deploy/train/paper_r50.yaml): the project's own ResNet-50 takes a
torchvision-layout ImageNet state dict key for key, and the preset builds and trains a
step on the CPU at a reduced image size."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from lasp.shared.data.reader import Dataset
from lasp.shared.model import LASPDetector
from lasp.shared.model.resnet import BackboneWeightsError, ResNet50Backbone, load_backbone_weights
from lasp.shared.training import TrainConfig
from lasp.shared.training.denoising import forward_clip
from lasp.shared.training.loop import clip_tensors, make_optimizer
from lasp.shared.training.losses import LASPCriterion
from lasp.shared.training.sampling import ClipSampler, step_rng

PRESET = Path(__file__).resolve().parents[1] / "deploy" / "train" / "paper_r50.yaml"


def torchvision_resnet50_state() -> dict[str, torch.Tensor]:
    """A state dict with the key names and shapes of torchvision's resnet50().state_dict(),
    written out from torchvision's architecture (its Bottleneck: conv1 1x1, conv2 3x3, conv3
    1x1 at 4x the width; downsample.0/.1 in each stage's first block; fc to 1000 classes),
    not from our module, and filled with random numbers."""
    g = torch.Generator().manual_seed(0)
    out: dict[str, torch.Tensor] = {}

    def conv(name: str, cout: int, cin: int, k: int) -> None:
        out[f"{name}.weight"] = torch.randn(cout, cin, k, k, generator=g)

    def bn(name: str, c: int) -> None:
        out[f"{name}.weight"] = torch.rand(c, generator=g) + 0.5
        out[f"{name}.bias"] = torch.randn(c, generator=g)
        out[f"{name}.running_mean"] = torch.randn(c, generator=g)
        out[f"{name}.running_var"] = torch.rand(c, generator=g) + 0.5
        out[f"{name}.num_batches_tracked"] = torch.tensor(1000)

    conv("conv1", 64, 3, 7)
    bn("bn1", 64)
    cin = 64
    for i, (blocks, width) in enumerate(zip((3, 4, 6, 3), (64, 128, 256, 512), strict=True)):
        for j in range(blocks):
            p = f"layer{i + 1}.{j}"
            conv(f"{p}.conv1", width, cin, 1)
            bn(f"{p}.bn1", width)
            conv(f"{p}.conv2", width, width, 3)
            bn(f"{p}.bn2", width)
            conv(f"{p}.conv3", width * 4, width, 1)
            bn(f"{p}.bn3", width * 4)
            if j == 0:
                conv(f"{p}.downsample.0", width * 4, cin, 1)
                bn(f"{p}.downsample.1", width * 4)
            cin = width * 4
    out["fc.weight"] = torch.randn(1000, 2048, generator=g)
    out["fc.bias"] = torch.randn(1000, generator=g)
    return out


def test_a_torchvision_resnet50_state_dict_loads_key_for_key(tmp_path: Path) -> None:
    state = torchvision_resnet50_state()
    assert len(state) == 320  # torchvision's resnet50().state_dict() holds 320 entries
    cfg = TrainConfig.load(PRESET).model
    backbone = ResNet50Backbone(cfg)
    ours = backbone.body.state_dict()
    assert set(ours) == set(state) - {"fc.weight", "fc.bias"}  # no missing, no unexpected
    path = tmp_path / "resnet50.pth"
    torch.save({"state_dict": {f"module.{k}": v for k, v in state.items()}}, path)
    report = load_backbone_weights(backbone, path)
    assert "320" not in report and "318 tensors" in report and "fc.weight" in report
    loaded = backbone.body.state_dict()
    assert all(torch.equal(loaded[k], state[k]) for k in loaded)
    broken = dict(state)
    broken["layer2.0.shortcut.weight"] = broken.pop("layer2.0.downsample.0.weight")
    with pytest.raises(BackboneWeightsError, match=r"layer2\.0\.downsample\.0\.weight"):
        load_backbone_weights(ResNet50Backbone(cfg), broken)


def test_the_paper_preset_is_the_papers_recipe() -> None:
    cfg = TrainConfig.load(PRESET)
    m = cfg.model
    assert (m.backbone, m.embed_dims, m.num_layers, m.ode_bases, m.num_modes) == \
        ("resnet50", 256, 6, 10, 6)
    assert (m.image_height, m.image_width, m.num_queries, m.num_propagated) == (256, 704, 644, 256)
    assert (cfg.lr, cfg.batch_size, cfg.segments_per_scene, cfg.stream) == (4e-4, 8, 6, True)
    assert cfg.min_lr_ratio < 0.01 and cfg.warmup_steps > 0  # warmup, then cosine to ~0
    assert sum(p.numel() for p in ResNet50Backbone(m).body.parameters()) == 23_508_032


def test_the_paper_preset_trains_a_step_on_the_cpu(model_world: Dataset) -> None:
    """One forward/backward and update of the full R50 preset at 64 x 176 (a quarter of
    its 256 x 704 in each side) on one frame of a small world."""
    cfg = TrainConfig.load(PRESET)
    cfg = replace(cfg, model=replace(cfg.model, image_height=64, image_width=176))
    torch.manual_seed(0)
    model = LASPDetector(cfg.model)
    model.backbone.freeze_batch_norm()
    model.train()
    clips = ClipSampler(model_world, 1, cfg.intervals).batch(step_rng(0, 0), 1)
    frames, targets = clip_tensors(model_world, clips, cfg.model, cfg.recipe)
    assert frames[0].images.shape[-2:] == (64, 176)
    outputs, _ = forward_clip(model, frames, targets, cfg.recipe)
    assert outputs[0].dense is not None and outputs[0].dense.heat.shape[-2:] == (4, 11)
    losses = LASPCriterion(cfg.model, cfg.recipe).clip(outputs, targets)
    assert torch.isfinite(losses["loss"])
    opt = make_optimizer(model, cfg)
    before = model.backbone.body.layer4[2].conv3.weight.detach().clone()
    opt.zero_grad()
    losses["loss"].backward()
    frozen = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert frozen == []
    assert model.backbone.body.bn1.weight.grad is None  # frozen batch norm takes no step
    opt.step()
    assert not torch.equal(before, model.backbone.body.layer4[2].conv3.weight)
