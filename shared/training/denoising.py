"""Query denoising (DN-DETR): noised copies of the ground truth as extra queries.

Each denoising query knows its target, so it trains the decoder to *refine a
box near the right place* without waiting for the Hungarian matching to settle —
the main reason DN speeds up DETR-style convergence. An attention mask keeps
the matching queries from seeing them (they would leak the answer) and the
groups from seeing each other (`attention_allowed`: the network's own mask, in
shared/model/decoder.py).

`forward_clip` is the network's forward pass in training mode: frame after frame,
the memory carried, each frame given the denoising queries of its targets and the
recipe's training-time switches (`traj_train_topk`, `detach_memory`). The
detector itself reads no recipe.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..model.config import ModelConfig
from ..model.detector import LASPDetector
from ..model.inputs import FrameBatch, FrameTargets
from ..model.memory import MemoryQueue
from ..model.outputs import DenoisingQueries, FrameOutput
from ..model.position import normalize_points
from .recipe import RecipeConfig


def make_denoising(
    targets: Sequence[FrameTargets], cfg: ModelConfig, recipe: RecipeConfig,
    generator: torch.Generator | None = None, item_seeds: Sequence[int] | None = None,
) -> DenoisingQueries | None:
    """G groups of every GT box with centre noise (fraction of its half size) and label flips.

    G and the noise are the recipe's `dn_groups`, `dn_box_noise` and `dn_label_noise`;
    the classes and the range are the network's (`cfg`).

    `item_seeds` (one per item) draws each item's noise from a generator of its own, so
    an item's queries do not depend on which other items share its batch: a batch split
    over data-parallel processes then trains exactly as the whole batch in one. A frame
    without any box gets empty groups (no query), so the label embedding stays in the
    graph with its true, zero gradient (DDP needs every parameter used on every rank).
    """
    n_max = max((len(t) for t in targets), default=0)
    if recipe.dn_groups <= 0:
        return None
    b, g = len(targets), recipe.dn_groups
    dev = targets[0].center.device
    centre = torch.zeros(b, n_max, 3, device=dev)
    half = torch.zeros(b, n_max, 3, device=dev)
    labels = torch.zeros(b, n_max, dtype=torch.long, device=dev)
    index = torch.full((b, n_max), -1, dtype=torch.long, device=dev)
    for i, t in enumerate(targets):
        n = len(t)
        centre[i, :n], half[i, :n], labels[i, :n] = t.center, t.size / 2, t.labels
        index[i, :n] = torch.arange(n, device=dev)
    centre, half = centre.repeat(1, g, 1), half.repeat(1, g, 1)
    labels, index = labels.repeat(1, g), index.repeat(1, g)
    if item_seeds is None:
        u = torch.rand(centre.shape, generator=generator, device=dev) * 2 - 1
        flip = torch.rand(labels.shape, generator=generator, device=dev) < recipe.dn_label_noise
        rand_labels = torch.randint(0, cfg.num_classes, labels.shape, generator=generator,
                                    device=dev)
    else:
        u, flip, rand_labels = _item_noise(targets, item_seeds, g, n_max, cfg.num_classes,
                                           recipe.dn_label_noise)
        u, flip, rand_labels = u.to(dev), flip.to(dev), rand_labels.to(dev)
    noisy = centre + u * half * recipe.dn_box_noise
    labels = torch.where(flip, rand_labels, labels)
    return DenoisingQueries(
        ref_norm=normalize_points(noisy, cfg.pc_range).clamp(0, 1), labels=labels,
        gt_index=index, valid=index >= 0, groups=g, per_group=n_max,
    )


def _item_noise(targets: Sequence[FrameTargets], seeds: Sequence[int], groups: int, n_max: int,
                num_classes: int, label_noise: float
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Box noise (B, G * n_max, 3) in [-1, 1), label flips and random labels (B, G * n_max),
    item b's from a CPU generator seeded by seeds[b] (the same numbers on any device);
    padding slots get zeros (their queries are invalid)."""
    if len(seeds) != len(targets):
        raise ValueError(f"{len(seeds)} item seeds for {len(targets)} items")
    b = len(targets)
    u = torch.zeros(b, groups, n_max, 3)
    flip = torch.zeros(b, groups, n_max, dtype=torch.bool)
    rand = torch.zeros(b, groups, n_max, dtype=torch.long)
    for i, (t, seed) in enumerate(zip(targets, seeds, strict=True)):
        n = len(t)
        gen = torch.Generator().manual_seed(int(seed))
        u[i, :, :n] = torch.rand(groups, n, 3, generator=gen) * 2 - 1
        flip[i, :, :n] = torch.rand(groups, n, generator=gen) < label_noise
        rand[i, :, :n] = torch.randint(0, num_classes, (groups, n), generator=gen)
    return u.flatten(1, 2), flip.flatten(1), rand.flatten(1)


def forward_clip(
    model: LASPDetector,
    frames: Sequence[FrameBatch],
    targets: Sequence[Sequence[FrameTargets]] | None,
    recipe: RecipeConfig,
    memory: MemoryQueue | None = None,
    item_seeds: Sequence[Sequence[int]] | None = None,
) -> tuple[list[FrameOutput], MemoryQueue]:
    """A clip of T frame batches (item b of every batch is one clip), memory carried.

    In training mode each frame's denoising queries are drawn from its targets
    (`targets[t]`, None: none) just before its forward pass, and the recipe's
    `traj_train_topk` and `detach_memory` go with it; in eval mode the targets are unused.
    `item_seeds[t][b]` (optional) seeds item b's denoising noise of frame t
    (`make_denoising`).
    """
    outputs = []
    for t, batch in enumerate(frames):
        dn = None
        if model.training and targets is not None:
            dn = make_denoising(targets[t], model.cfg, recipe,
                                item_seeds=None if item_seeds is None else item_seeds[t])
        out, memory = model.forward_frame(batch, memory, dn,
                                          train_traj_topk=recipe.traj_train_topk,
                                          detach_memory=recipe.detach_memory)
        outputs.append(out)
    assert memory is not None
    return outputs, memory


class ClipForward(torch.nn.Module):
    """`forward_clip` as one module call: DistributedDataParallel wraps this, so the T
    frames of a step are one forward (one gradient all-reduce in its backward)."""

    def __init__(self, model: LASPDetector, recipe: RecipeConfig) -> None:
        super().__init__()
        self.model = model
        self.recipe = recipe

    def forward(self, frames: Sequence[FrameBatch],
                targets: Sequence[Sequence[FrameTargets]] | None,
                memory: MemoryQueue | None = None,
                item_seeds: Sequence[Sequence[int]] | None = None,
                ) -> tuple[list[FrameOutput], MemoryQueue]:
        return forward_clip(self.model, frames, targets, self.recipe, memory, item_seeds)
