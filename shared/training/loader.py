"""The training data pipeline: a torch.utils.data loader whose workers decode the JPEGs
and build the targets while the model trains on the step before.

What a step trains on is a function of (seed, step) (sampling.step_rng), and the
streaming cursors only advance: so the training process draws each step's *order* (the
frames of its items, a few integers; the clip sampler, or the stream sampler for the
whole batch, then this rank's share) and the workers turn orders into tensors. The
loader runs ahead of the training by `prefetch` orders a worker, so an order carries
the stream sampler's state just after it: the checkpoint of step s saves the state of
the order of step s, not that of the prefetched ones. Decoding and targets draw
nothing at random, so the batches are the same with any number of workers (test).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import cv2
import torch
from torch.utils.data import DataLoader
from torch.utils.data import Dataset as TorchDataset

from ..data.reader import Dataset
from ..model.config import ModelConfig
from ..model.inputs import FrameBatch, FrameTargets, frame_targets, make_batch
from .recipe import RecipeConfig
from .sampling import ClipSampler, step_rng
from .streaming import StreamSampler


@dataclass(frozen=True)
class StepOrder:
    """What one step trains on: per frame t, per item of this rank, (scene, sweep) of the
    input and of its label frame (they differ when forecasting), the reset flags, and
    the log fields of the whole batch."""

    step: int
    inputs: list[list[tuple[int, int]]]  # [t][b]
    labels: list[list[tuple[int, int]]]  # [t][b]
    reset: list[list[bool]] | None  # streaming only
    gaps: list[list[int]]  # whole batch, for the log
    frames: list[list[int]] | None  # streaming: sweep indices of the whole batch, for the log
    full_reset: list[list[bool]] | None
    stream_state: dict | None  # the stream sampler just after this step


@dataclass(frozen=True)
class StepBatch:
    """A step's tensors: FrameBatches [t] and targets [t][b], with their order."""

    frames: list[FrameBatch]
    targets: list[list[FrameTargets]]
    order: StepOrder

    def pin_memory(self) -> StepBatch:
        """Page-locked copies, for asynchronous host-to-GPU copies (DataLoader's pin_memory
        calls this in its pinning thread)."""
        return StepBatch([f.pin_memory() for f in self.frames],
                         [[t.pin_memory() for t in row] for row in self.targets], self.order)

    def to(self, device: torch.device) -> StepBatch:
        if device.type == "cpu":
            return self
        pinned = self.frames[0].images.is_pinned()  # then the copies need not block
        return StepBatch([f.to(device, pinned) for f in self.frames],
                         [[t.to(device, pinned) for t in row] for row in self.targets],
                         self.order)


def scene_positions(ds: Dataset) -> dict[str, int]:
    """Scene token -> its index in `ds.scenes`."""
    return {s.token: i for i, s in enumerate(ds.scenes)}


class StepOrders:
    """The orders of steps [start, stop) for one rank, drawn lazily in the training
    process (a DataLoader's sampler: it iterates in the main process)."""

    def __init__(self, ds: Dataset, sampler: ClipSampler | StreamSampler, seed: int,
                 batch_size: int, clip_len: int, share: slice, start: int, stop: int,
                 forecast: bool = False) -> None:
        self.ds, self.sampler, self.seed = ds, sampler, seed
        self.batch_size, self.clip_len, self.share = batch_size, clip_len, share
        self.start, self.stop, self.forecast = start, stop, forecast
        self.scene = scene_positions(ds)

    def __len__(self) -> int:
        return self.stop - self.start

    def __iter__(self) -> Iterator[StepOrder]:
        for step in range(self.start, self.stop):
            yield self.order(step)

    def order(self, step: int) -> StepOrder:
        rng = step_rng(self.seed, step)
        sl = self.share

        def where(frame: Any) -> tuple[int, int]:  # small to send to a worker
            return self.scene[frame.scene_token], int(frame.index)

        if isinstance(self.sampler, StreamSampler):
            full = self.sampler.window(rng, self.clip_len)
            window = full.items(sl)
            inputs = [[where(f) for f in row] for row in window.frames]
            return StepOrder(step, inputs, inputs, window.reset, full.gaps,
                             [[f.index for f in row] for row in full.frames], full.reset,
                             self.sampler.state_dict())
        clips = self.sampler.batch(rng, self.batch_size)
        mine = clips[sl]
        t = len(mine[0].frames)
        inputs = [[where(c.frames[i]) for c in mine] for i in range(t)]
        labels = ([[where(c.labels[i]) for c in mine] for i in range(t)]
                  if self.forecast else inputs)
        return StepOrder(step, inputs, labels, None, [c.gaps.tolist() for c in clips], None,
                         None, None)


class StepTensors(TorchDataset):
    """Orders to tensors (what a worker runs): decode, resize, targets."""

    def __init__(self, ds: Dataset, model_cfg: ModelConfig, recipe: RecipeConfig) -> None:
        self.ds, self.model_cfg, self.recipe = ds, model_cfg, recipe

    def __len__(self) -> int:  # indexed by orders, not integers
        raise TypeError("StepTensors is indexed by StepOrder")

    def _frame(self, where: tuple[int, int]) -> Any:
        return self.ds.scenes[where[0]].frames[where[1]]

    def __getitem__(self, order: StepOrder) -> StepBatch:  # type: ignore[override]
        cfg, recipe = self.model_cfg, self.recipe
        frames, targets = [], []
        for t, row in enumerate(order.inputs):
            inputs = [self._frame(w) for w in row]
            frames.append(make_batch(inputs, cfg,
                                     reset=None if order.reset is None else order.reset[t]))
            targets.append([
                frame_targets(self.ds, f, cfg,
                              label_frame=self._frame(lw) if recipe.forecast else None,
                              visible_only=recipe.visible_targets)
                for f, lw in zip(inputs, order.labels[t], strict=True)])
        return StepBatch(frames, targets, order)


def _worker_init(_: int) -> None:
    """One thread a worker: the workers are the parallelism, and the training process
    keeps its cores."""
    torch.set_num_threads(1)
    cv2.setNumThreads(1)


def _identity(x: StepBatch) -> StepBatch:
    return x


def step_loader(orders: StepOrders, tensors: StepTensors, workers: int = 0,
                prefetch: int = 2, pin_memory: bool = False) -> DataLoader:
    """The steps' batches in step order: `workers` processes (0: in this one) decode
    `prefetch` steps ahead each; `pin_memory` (a CUDA run) pins them for the copy."""
    extra: dict[str, Any] = {}
    if workers > 0:
        # spawned, not forked: a fork of a process whose OpenMP or OpenCV thread pools
        # have run (the training process's have) can deadlock in the child
        extra = {"prefetch_factor": prefetch, "worker_init_fn": _worker_init,
                 "persistent_workers": False, "multiprocessing_context": "spawn"}
    # a generator of its own: the loader draws its workers' base seed from it, and from
    # torch's global one otherwise, which would shift the training's draws on a resume
    gen = torch.Generator().manual_seed(orders.start)
    return DataLoader(tensors, batch_size=None, sampler=orders, num_workers=workers,
                      collate_fn=_identity, pin_memory=pin_memory, generator=gen, **extra)
