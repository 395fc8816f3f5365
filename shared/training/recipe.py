"""`RecipeConfig`: how a LASP network is trained, JSON-serialisable.

The recipe holds the targets (forecasting, visible-only), the query denoising
(`dn_*`, read by `denoising.make_denoising`), the training-time switches of the
forward pass (`traj_train_topk`, `detach_memory`, passed by `denoising.forward_clip`),
the Hungarian matching costs and the loss weights (`losses.LASPCriterion`). None of
it builds a module or changes an inference output: the network is the ModelConfig
(shared/model/config.py), which knows nothing of this file. A training run is
`TrainConfig.model` + `TrainConfig.recipe`; a checkpoint stores both, the recipe as
a mapping the network carries unread (`Checkpoint.recipe`, shared/model/checkpoint.py).

Configs and checkpoints written before the split are flat: the recipe's keys among
the model's. `split_config` reads either form.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

from ..config_fields import unknown_fields
from ..model.config import MODEL_FIELDS, ModelConfig

MODE_TARGETS = ("anchor", "nearest")


@dataclass
class RecipeConfig:
    """The training recipe of a LASP network: targets, query denoising, matching and loss.

    Read by the training loop (targets), `make_denoising` (the denoising queries),
    `forward_clip` (the switches it passes to `LASPDetector.forward_frame` in training
    mode), `LASPCriterion` (loss and matching). None of it builds a module or changes an
    inference output.
    """

    # -- targets (the training loop and its clip sampler)
    # supervise frame t with the labels at t + forecast_tau_s (StreamYOLO-style
    # "Forecasting" row); the network is the same
    forecast: bool = False
    forecast_tau_s: float = 0.0  # 0: use the clip's own next-frame interval as tau
    # supervise only objects the scorer scores: those with at least one point (visible
    # pixel in the synthetic world; unknown counts kept). Otherwise never-seen objects are
    # targets, and the memory is rewarded for keeping alive what evaluation calls false
    visible_targets: bool = False

    # -- the forward pass in training mode (denoising.py; LASPDetector ignores them in
    # eval mode)
    dn_groups: int = 3  # query-denoising groups (0 disables)
    dn_box_noise: float = 0.4  # centre noise, fraction of the box half size
    dn_label_noise: float = 0.2  # probability of a flipped class label
    # queries given trajectories in training (by score; 0: every matching query). The
    # trajectory loss only reaches matched queries, and the head's cost grows with
    # queries x modes, so a top-k like inference's (ModelConfig.traj_topk) saves most of it.
    traj_train_topk: int = 0
    detach_memory: bool = True  # memory embeddings carry no gradient into older frames

    # -- Hungarian matching (cost weights; the focal cost uses focal_alpha / focal_gamma)
    match_cls: float = 2.0
    match_box: float = 0.25

    # -- loss (LASPCriterion)
    focal_alpha: float = 0.25  # classification focal loss (and the matching's focal cost)
    focal_gamma: float = 2.0
    loss_cls: float = 2.0  # weights of the loss parts in the total (matching and DN queries)
    loss_box: float = 0.25
    loss_attr: float = 0.2
    loss_traj: float = 0.2
    loss_mode: float = 0.5
    # what the mode classifier learns to pick: "anchor", the mode whose intention anchor is
    # nearest the GT's last waypoint (the mode the regression trains), or "nearest", the mode
    # whose own prediction is nearest the GT over its first `mode_target_steps` waypoints
    # (0: all), i.e. the mode a compensator should follow at the horizons it answers
    mode_target: str = "anchor"
    mode_target_steps: int = 0
    loss_dense: float = 1.0
    # per box-code weights: x, y, z, log w, log l, log h, sin, cos, vx, vy (box L1; the first
    # 8 also weight the matching's box cost)
    code_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2)
    # velocity L1 of a GT box weighted 1 + loss_vel_moving * min(speed, 5 m/s) / 5 m/s: in a
    # world where most objects stand, the unweighted L1 optimum is ~0 m/s for any doubt
    loss_vel_moving: float = 0.0
    # per-class loss weights (classification column and box L1 of a matched GT of that
    # class), one per ModelConfig.num_classes; empty: all 1. Training fills them from
    # `TrainConfig.class_balance`.
    class_weights: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        self.code_weights = tuple(self.code_weights)
        self.class_weights = tuple(self.class_weights)
        if len(self.code_weights) != 10:
            raise ValueError("code_weights needs 10 numbers")
        if self.class_weights and min(self.class_weights) <= 0:
            raise ValueError("class_weights needs positive numbers (or none)")
        if self.mode_target not in MODE_TARGETS:
            raise ValueError(f"mode_target {self.mode_target!r}: one of {MODE_TARGETS}")
        if self.mode_target_steps < 0:
            raise ValueError("mode_target_steps must be >= 0")

    def check(self, model: ModelConfig) -> None:
        """Refuse (ValueError) a recipe that does not fit the network `model` describes."""
        if self.class_weights and len(self.class_weights) != model.num_classes:
            raise ValueError(f"class_weights needs {model.num_classes} positive numbers "
                             "(or none)")

    # -- JSON
    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RecipeConfig:
        unknown = unknown_fields(cls, data)
        if unknown:
            raise ValueError(f"unknown RecipeConfig fields: {unknown}")
        return cls(**data)

    @classmethod
    def from_flat(cls, data: Mapping[str, Any]) -> RecipeConfig:
        """The recipe keys of a flat (pre-split) model config; the model's keys are ignored."""
        return cls(**{k: v for k, v in data.items() if k in RECIPE_FIELDS})

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> RecipeConfig:
        return cls.from_dict(json.loads(text))


RECIPE_FIELDS = frozenset(f.name for f in fields(RecipeConfig))
assert not RECIPE_FIELDS & MODEL_FIELDS, "a field in both configs"


def split_config(data: Mapping[str, Any], recipe: Mapping[str, Any] | None = None
                 ) -> tuple[ModelConfig, RecipeConfig]:
    """A model config mapping of either form (+ a separate recipe mapping) -> both configs.

    A flat mapping (configs and checkpoints written before the split) has the recipe's
    keys among the model's: they move to the recipe. A key given both there and in
    `recipe` is an error (ValueError), as is a key of neither config.
    """
    if not isinstance(data, Mapping):
        raise ValueError("a model config must be a mapping")
    unknown = sorted(set(data) - MODEL_FIELDS - RECIPE_FIELDS)
    if unknown:
        raise ValueError(f"unknown ModelConfig fields: {unknown}")
    model, flat = ModelConfig.split(data)
    recipe = dict(recipe or {})
    twice = sorted(set(flat) & set(recipe))
    if twice:
        raise ValueError(f"recipe fields given both in the model config and the recipe: {twice}")
    return model, RecipeConfig.from_dict(flat | recipe)


def tiny_recipe(**overrides: object) -> RecipeConfig:
    """The recipe tests and smoke runs train `tiny_config` models with (2 denoising groups)."""
    base: dict[str, object] = dict(dn_groups=2)
    base.update(overrides)
    return RecipeConfig(**base)
