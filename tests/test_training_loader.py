"""The training data loader (shared/training/loader.py): worker processes decode and build
targets, and the batches are those of the in-process path, step for step."""

from __future__ import annotations

from dataclasses import fields, replace
from pathlib import Path

import pytest
import torch
from helpers.world import make_world

from lasp.shared.data.reader import Dataset
from lasp.shared.training import TrainConfig
from lasp.shared.training.distributed import DistContext
from lasp.shared.training.loader import StepOrders, StepTensors, step_loader
from lasp.shared.training.loop import clip_tensors, window_tensors
from lasp.shared.training.sampling import ClipSampler, step_rng
from lasp.shared.training.streaming import StreamSampler

SMOKE = Path(__file__).resolve().parents[1] / "deploy" / "train" / "smoke.json"


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_world(tmp_path_factory.mktemp("loader_world"), scenes=2, duration=2.0,
                      width=160, height=90, split_val=0.0)


def same(a: object, b: object) -> None:
    """Two FrameBatches or FrameTargets hold equal tensors (NaN where NaN)."""
    assert type(a) is type(b)
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert x.dtype == y.dtype and x.shape == y.shape, f.name
        assert torch.equal(torch.nan_to_num(x), torch.nan_to_num(y)), f.name


def run(ds: Dataset, cfg: TrainConfig, sampler, workers: int, share: slice, steps: int
        ) -> list:
    orders = StepOrders(ds, sampler, cfg.seed, cfg.batch_size, cfg.clip_len, share, 0, steps)
    return list(step_loader(orders, StepTensors(ds, cfg.model, cfg.recipe), workers=workers,
                            prefetch=2))


@pytest.mark.parametrize("stream", [False, True], ids=["clips", "stream"])
def test_workers_give_the_batches_of_the_in_process_path(world: Path, stream: bool) -> None:
    """Two workers, each 2 steps ahead, give rank 1's batches exactly as the loop's own
    in-process path builds them (no worker: the same), resets and stream state
    included."""
    cfg = replace(TrainConfig.load(SMOKE), batch_size=4, stream=stream)
    ds = Dataset(world, split="train")
    share = DistContext(rank=1, world_size=2).shard(4)

    def sampler():
        return (StreamSampler(ds, cfg.intervals, 4, cfg.segments_per_scene) if stream
                else ClipSampler(ds, cfg.clip_len, cfg.intervals))

    steps = 5
    with_workers = run(ds, cfg, sampler(), 2, share, steps)
    without = run(ds, cfg, sampler(), 0, share, steps)
    ref = sampler()
    assert [b.order.step for b in with_workers] == list(range(steps))
    for step, (a, b) in enumerate(zip(with_workers, without, strict=True)):
        if stream:
            window = ref.window(step_rng(cfg.seed, step), cfg.clip_len).items(share)
            frames, targets = window_tensors(ds, window, cfg.model, cfg.recipe)
            # the state of the step itself, not of the steps the workers ran ahead to
            assert a.order.stream_state == ref.state_dict()
        else:
            clips = ref.batch(step_rng(cfg.seed, step), cfg.batch_size)[share]
            frames, targets = clip_tensors(ds, clips, cfg.model, cfg.recipe)
        for got in (a, b):
            assert len(got.frames) == len(frames) == cfg.clip_len
            for x, y in zip(got.frames, frames, strict=True):
                same(x, y)
            for row_x, row_y in zip(got.targets, targets, strict=True):
                assert len(row_x) == len(row_y) == 2
                for x, y in zip(row_x, row_y, strict=True):
                    same(x, y)
    if stream:  # resets happen and travel with the frames
        assert any(bool(f.reset.any()) for b in with_workers for f in b.frames)
