"""fp16 training (GPUs without bf16 units): fp16 autocast with a scaled loss. On the CPU
(fp16 autocast runs here too, slowly) the scaler's work is checked: the gradients are
unscaled before clipping, the scale is saved for a resume."""

from __future__ import annotations

import copy
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from lasp.shared.data.reader import Dataset
from lasp.shared.model import LASPDetector, load_checkpoint
from lasp.shared.model.precision import compute_precision
from lasp.shared.training import TrainConfig
from lasp.shared.training.loop import clip_tensors, make_optimizer, train, training_step
from lasp.shared.training.losses import LASPCriterion
from lasp.shared.training.sampling import ClipSampler, step_rng

SMOKE = Path(__file__).resolve().parents[1] / "deploy" / "train" / "smoke.json"


def test_fp16_autocast_computes_in_half_precision() -> None:
    a = torch.randn(4, 8)
    with compute_precision("fp16"):
        assert (a @ a.T).dtype == torch.float16
    with compute_precision("bf16"):
        assert (a @ a.T).dtype == torch.bfloat16


def test_the_scaled_fp16_step_clips_and_applies_the_unscaled_gradient(
        model_world: Dataset) -> None:
    """With a loss scale of 2**12, the clipped norm and the update are those of the
    unscaled gradient: the same step as without a scaler, to fp16 rounding."""
    cfg = TrainConfig.load(SMOKE)
    clips = ClipSampler(model_world, 1, cfg.intervals).batch(step_rng(0, 0), 1)
    frames, targets = clip_tensors(model_world, clips, cfg.model, cfg.recipe)
    torch.manual_seed(0)
    base = LASPDetector(cfg.model).train()
    norms, weights = [], []
    for scaler in (None, torch.amp.GradScaler("cpu", init_scale=2.0 ** 12)):
        model = copy.deepcopy(base)
        opt = make_optimizer(model, cfg)
        torch.manual_seed(1)  # the same denoising noise
        _, norm, finite, _ = training_step(model, LASPCriterion(cfg.model, cfg.recipe), opt,
                                           frames, targets, "fp16", 35.0, scaler=scaler)
        assert finite
        norms.append(norm)
        weights.append(model.heads[0].cls[0].weight.detach().clone())
    assert norms[1] == pytest.approx(norms[0], rel=0.02)
    assert torch.allclose(weights[0], weights[1], atol=1e-5)


def test_an_fp16_run_saves_its_loss_scale(model_world: Dataset, tmp_path: Path) -> None:
    cfg = replace(TrainConfig.load(SMOKE), precision="fp16", steps=1, stream=False,
                  clip_len=1, batch_size=1)
    train(cfg, model_world.root, tmp_path, progress=False)
    _, extra = load_checkpoint(tmp_path / "checkpoint_last.pt")
    assert extra["grad_scaler"]["scale"] > 0
