"""The precision switch: bf16 autocast for inference and training, fp32 everywhere it must be."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from lasp.shared.data.reader import Dataset
from lasp.shared.detectors.registry import make_detector
from lasp.shared.model import (
    LASPDetector,
    frame_targets,
    make_batch,
    save_checkpoint,
    tiny_config,
)
from lasp.shared.model.precision import check_precision, compute_precision, outputs_to_float
from lasp.shared.training.config import TrainConfig, TrainConfigError
from lasp.shared.training.denoising import forward_clip
from lasp.shared.training.losses import LASPCriterion
from lasp.shared.training.recipe import tiny_recipe


@pytest.fixture(scope="module")
def world(model_world: Dataset) -> Dataset:
    return model_world


def test_bf16_inference_is_close_to_fp32_and_hands_back_fp32(world: Dataset) -> None:
    torch.manual_seed(0)
    model = LASPDetector(tiny_config(velocity_cue=True, num_proposals=4)).eval()
    cfg = model.cfg
    b0, b1 = (make_batch([f], cfg) for f in (world.frames[0], world.frames[3]))
    ref, _ = model.step(b0)
    out, mem = model.step(b0, precision="bf16")
    assert mem.embed.dtype == torch.float32 and mem.ego_pose.dtype == torch.float64
    # (a second frame is not compared: which near-tied queries of an untrained model
    # enter the memory may flip between precisions)
    nxt, _ = model.step(b1, mem, precision="bf16")
    assert nxt.code.dtype == torch.float32 and torch.isfinite(nxt.code).all()
    # per-query outputs (trajectories go to the top-scoring queries, a selection that
    # near-tied scores of an untrained model may flip)
    for name in ("logits", "code", "attr"):
        a, b = getattr(ref, name), getattr(out, name)
        assert b.dtype == torch.float32, name
        scale = a.abs().amax().clamp(min=1.0)
        # bf16 keeps ~3 significant digits: a few percent of the range after 2 frames
        assert (a - b).abs().amax() / scale < 0.1, name
    assert not torch.equal(ref.logits, out.logits)  # it really ran in another precision


def test_bf16_training_step_has_fp32_loss_and_finite_gradients(world: Dataset) -> None:
    torch.manual_seed(0)
    model = LASPDetector(tiny_config(num_proposals=4)).train()
    recipe = tiny_recipe()
    cfg = model.cfg
    clip = [world.frames[0], world.frames[3]]
    tg = [[frame_targets(world, f, cfg)] for f in clip]
    with compute_precision("bf16"):
        outs, _ = forward_clip(model, [make_batch([f], cfg) for f in clip], tg, recipe)
    assert outs[0].logits.dtype == torch.bfloat16  # autocast reached the heads
    losses = LASPCriterion(cfg, recipe).clip([outputs_to_float(o) for o in outs], tg)
    assert losses["loss"].dtype == torch.float32 and torch.isfinite(losses["loss"])
    losses["loss"].backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(g.dtype == torch.float32 and torch.isfinite(g).all() for g in grads)


def test_unknown_precisions_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="precision must be one of"):
        check_precision("fp16")
    with pytest.raises(TrainConfigError, match="precision"):
        TrainConfig(precision="int4")
    model = LASPDetector(tiny_config())
    save_checkpoint(tmp_path / "m.pt", model)
    with pytest.raises(ValueError, match="precision"):
        make_detector("lasp", checkpoint=str(tmp_path / "m.pt"), precision="half")
    plugin = make_detector("lasp", checkpoint=str(tmp_path / "m.pt"), precision="bf16")
    assert "bf16" in plugin.description  # the report names what ran


def test_the_worker_passes_the_precision_to_plugins_that_take_one() -> None:
    from lasp.commands.serve import parse_service
    from lasp.shared.detectors.worker import plugin_options

    def options(argv: list[str], env: dict[str, str] | None = None) -> dict:
        with pytest.MonkeyPatch.context() as mp:
            mp.delenv("LASP_PRECISION", raising=False)
            for k, v in (env or {}).items():
                mp.setenv(k, v)
            return plugin_options(parse_service("detector", argv)[0].worker)

    ck = ["--detector", "lasp", "--checkpoint", "m.pt"]
    assert options(ck)["precision"] == "fp32"
    assert options([*ck, "--precision", "bf16"])["precision"] == "bf16"
    assert options(ck, {"LASP_PRECISION": "bf16"})["precision"] == "bf16"
    rp = ["--detector", "replay", "--results", "r.json"]
    assert "precision" not in options(rp)  # compose passes fp32 to every plugin: fine
    with pytest.raises(ValueError, match="one precision only"):
        options([*rp, "--precision", "bf16"])
    with pytest.raises(SystemExit):
        options([*ck, "--precision", "fp16"])
