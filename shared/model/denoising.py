"""Query denoising (DN-DETR): noised copies of the ground truth as extra queries.

Each denoising query knows its target, so it trains the decoder to *refine a
box near the right place* without waiting for the Hungarian matching to settle —
the main reason DN speeds up DETR-style convergence. An attention mask keeps
the matching queries from seeing them (they would leak the answer) and the
groups from seeing each other.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from .config import ModelConfig, RecipeConfig
from .inputs import FrameTargets
from .outputs import DenoisingQueries
from .position import normalize_points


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


def attention_allowed(
    dn: DenoisingQueries | None, matching_valid: torch.Tensor, memory_valid: torch.Tensor
) -> torch.Tensor:
    """(B, D + M, D + M + T) True where query i may attend to key j.

    Keys are [denoising D | matching M | temporal memory T]. Invalid keys are
    never seen; matching queries never see denoising ones; groups see only
    themselves (and the matching queries and memory, as in DN-DETR).
    """
    b = matching_valid.shape[0]
    d = 0 if dn is None else dn.size
    parts = [matching_valid, memory_valid] if dn is None else [dn.valid, matching_valid,
                                                                memory_valid]
    key_valid = torch.cat(parts, 1)
    rows = d + matching_valid.shape[1]
    allowed = key_valid[:, None, :].expand(b, rows, -1).clone()
    if dn is not None:
        allowed[:, d:, :d] = False
        group = torch.arange(d, device=key_valid.device) // dn.per_group
        allowed[:, :d, :d] &= group[:, None] == group[None, :]
    return allowed
