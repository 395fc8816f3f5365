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
    generator: torch.Generator | None = None,
) -> DenoisingQueries | None:
    """G groups of every GT box with centre noise (fraction of its half size) and label flips.

    G and the noise are the recipe's `dn_groups`, `dn_box_noise` and `dn_label_noise`;
    the classes and the range are the network's (`cfg`).
    """
    n_max = max((len(t) for t in targets), default=0)
    if recipe.dn_groups <= 0 or n_max == 0:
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
    u = torch.rand(centre.shape, generator=generator, device=dev) * 2 - 1
    noisy = centre + u * half * recipe.dn_box_noise
    flip = torch.rand(labels.shape, generator=generator, device=dev) < recipe.dn_label_noise
    rand_labels = torch.randint(0, cfg.num_classes, labels.shape, generator=generator, device=dev)
    labels = torch.where(flip, rand_labels, labels)
    return DenoisingQueries(
        ref_norm=normalize_points(noisy, cfg.pc_range).clamp(0, 1), labels=labels,
        gt_index=index, valid=index >= 0, groups=g, per_group=n_max,
    )


def forward_clip(
    model: LASPDetector,
    frames: Sequence[FrameBatch],
    targets: Sequence[Sequence[FrameTargets]] | None,
    recipe: RecipeConfig,
    memory: MemoryQueue | None = None,
) -> tuple[list[FrameOutput], MemoryQueue]:
    """A clip of T frame batches (item b of every batch is one clip), memory carried.

    In training mode each frame's denoising queries are drawn from its targets
    (`targets[t]`, None: none) just before its forward pass, and the recipe's
    `traj_train_topk` and `detach_memory` go with it; in eval mode the targets are unused.
    """
    outputs = []
    for t, batch in enumerate(frames):
        dn = None
        if model.training and targets is not None:
            dn = make_denoising(targets[t], model.cfg, recipe)
        out, memory = model.forward_frame(batch, memory, dn,
                                          train_traj_topk=recipe.traj_train_topk,
                                          detach_memory=recipe.detach_memory)
        outputs.append(out)
    assert memory is not None
    return outputs, memory
