"""`ModelConfig` (the network) and `RecipeConfig` (how it is trained), JSON-serialisable.

`ModelConfig` holds what builds the network and decodes its outputs: every size,
layer count, switch and range a checkpoint needs to rebuild exactly the network a
training run produced. `RecipeConfig` holds the training recipe: loss weights,
focal and matching costs, query denoising, the training-time switches of the
forward pass and the forecasting targets. Nothing in it changes a module or an
inference output. A training run is `TrainConfig.model` + `TrainConfig.recipe`;
a checkpoint stores both (shared/model/checkpoint.py).

Configs written before the split are flat: one mapping with the recipe's keys
among the model's. `split_config` reads either form; `ModelConfig.from_dict`
ignores the recipe's keys and `RecipeConfig.from_flat` picks them out, so old
checkpoints and training configs load unchanged.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from ..classes import ATTRIBUTES, DETECTION_CLASSES
from ..config_fields import unknown_fields

TEMPORAL_MODES = ("none", "mln", "ode")
ODE_FORMS = ("residual", "paper")


@dataclass
class ModelConfig:
    """The network: what builds its modules and decodes their outputs (the checkpoint's
    `config`). How it is trained is the RecipeConfig."""

    # -- input
    image_height: int = 180  # network input size; frames are resized to it (intrinsics too)
    image_width: int = 320
    num_cameras: int = 6
    # detection range in the ego frame: x_min, y_min, z_min, x_max, y_max, z_max (m)
    pc_range: tuple[float, ...] = (-51.2, -51.2, -5.0, 51.2, 51.2, 3.0)
    num_classes: int = len(DETECTION_CLASSES)
    num_attributes: int = len(ATTRIBUTES)

    # -- image encoder (ResNet-style: a /4 stem, then stages; total stride 16)
    stem_channels: int = 32
    stage_channels: tuple[int, ...] = (48, 64, 96, 128)
    stage_blocks: tuple[int, ...] = (1, 1, 2, 2)
    stage_strides: tuple[int, ...] = (1, 2, 2, 1)

    # -- 3D position embedding (PETR)
    depth_bins: int = 16
    depth_min: float = 1.0
    depth_max: float = 60.0

    # -- sparse query decoder
    embed_dims: int = 128
    num_heads: int = 4
    ffn_dims: int = 256
    num_layers: int = 3
    num_queries: int = 256  # learnable new queries per frame
    # queries seeded each frame from the dense head's top heatmap peaks lifted to 3D by
    # its depth and offset (0: none; then the dense head is a training-only auxiliary)
    num_proposals: int = 0
    # > 0: a proposal within this BEV distance (m) of a propagated query's anchor that
    # scored at least proposal_suppress_score is dropped (not matched, not decoded): the
    # propagated query owns that object, and a fresh proposal would only duplicate it
    proposal_suppress_m: float = 0.0
    proposal_suppress_score: float = 0.3
    # decoder dropout (attention and FFN), active in training mode only; it stays here
    # because it is built into the decoder's layers
    dropout: float = 0.0
    # the decoder's cross-attention reads the image features average-pooled k x k (the
    # dense head and proposals keep full resolution): k * k fewer keys for the
    # cross-attention, which is about a tenth of a bf16 training step at k = 1
    token_pool: int = 1

    # -- memory queue and temporal alignment
    memory_len: int = 256  # entries kept (several frames' top-k)
    memory_topk: int = 64  # entries pushed per frame (by score)
    num_propagated: int = 64  # newest memory entries that rejoin the query set
    memory_max_age_s: float = 2.0  # entries older than this are dropped
    temporal: str = "ode"  # "none" | "mln" | "ode"
    ode_state_dims: int = 64  # size of the hidden state z
    ode_bases: int = 4  # K basis matrices sharing one orthogonal eigenbasis (the paper: 10)
    # "residual": x' = x + ψ(z(t)) with ψ linear, current queries through the same map;
    # "paper": x' = ψ(z(t)) with ψ a nonlinear layer mapping the advanced state back to the
    # query embedding (the paper's form); current queries are left as they are
    ode_form: str = "residual"
    # a learned embedding of each memory entry's age (and of the current frame's interval
    # since the newest memory entry) added to its position embedding, as StreamPETR's time
    # embedding: without it attention cannot tell a 0.5 s old key from a 2 s old one
    age_embedding: bool = False
    # velocity from each box's observed displacement against the nearest memory entry of
    # the last frames (heads.VelocityFromMotion); off in checkpoints trained before it existed
    velocity_cue: bool = False
    velocity_cue_max_dt_s: float = 0.7  # oldest memory entry the cue may associate with
    # associate with the oldest entry in reach (longest baseline) instead of the nearest
    velocity_cue_prefer_longest: bool = False
    # the reach of an association grows 12 m/s x Δt up to this bound (m; heads.associate)
    velocity_cue_radius_max_m: float = 4.0
    # gate each entry at where its own velocity puts it now, as a tracker does
    velocity_cue_gate_predicted: bool = False
    velocity_residual_max: float = 0.0  # > 0: the cue's residual is bounded by tanh (m/s)
    # entries scoring below this are never associated: a low-score background query
    # beside a real object would otherwise lend it a neighbour's displacement
    velocity_cue_min_score: float = 0.0
    # decoding: a box its attribute head calls not moving (cones, barriers always) gets
    # zero velocity and a standing trajectory (decode.decode_boxes)
    motion_gate: bool = False

    # -- intention-guided predictive head
    num_modes: int = 6  # K intention points per class
    traj_steps: int = 4
    traj_step_s: float = 0.5  # steps at 0.5, 1.0, 1.5, 2.0 s
    traj_layers: int = 2
    traj_topk: int = 100  # queries given trajectories at inference (by score)
    # every mode starts from the box's own constant-velocity path (velocity x t, agent frame)
    # and the layers learn the residual, so a well-measured mover is never predicted worse
    # than constant velocity; off: modes start on straight lines to the intention points
    traj_velocity_anchor: bool = False

    # -- auxiliary dense head
    # 2D centre heatmap + depth (+ offset) head on the image features: its loss trains the
    # encoder; with num_proposals > 0 its peaks also seed queries at inference
    aux_dense: bool = True

    extra: dict = field(default_factory=dict)  # free-form notes (e.g. the command that trained)

    def __post_init__(self) -> None:
        for name in ("pc_range", "stage_channels", "stage_blocks", "stage_strides"):
            setattr(self, name, tuple(getattr(self, name)))
        if self.ode_form not in ODE_FORMS:
            raise ValueError(f"ode_form must be one of {ODE_FORMS}, not {self.ode_form!r}")
        if self.proposal_suppress_m < 0:
            raise ValueError("proposal_suppress_m must be >= 0")
        if self.temporal not in TEMPORAL_MODES:
            raise ValueError(f"temporal must be one of {TEMPORAL_MODES}, not {self.temporal!r}")
        if self.embed_dims % self.num_heads:
            raise ValueError("embed_dims must be divisible by num_heads")
        if len(self.pc_range) != 6:
            raise ValueError("pc_range needs 6 numbers")
        if not len(self.stage_channels) == len(self.stage_blocks) == len(self.stage_strides):
            raise ValueError("stage_channels, stage_blocks and stage_strides differ in length")
        if self.token_pool < 1:
            raise ValueError("token_pool must be >= 1")
        if self.num_propagated > self.memory_len:
            raise ValueError("num_propagated cannot exceed memory_len")
        if self.num_proposals < 0 or (self.num_proposals and not self.aux_dense):
            raise ValueError("num_proposals must be >= 0 and needs aux_dense (its heatmap)")

    @property
    def num_current(self) -> int:
        """Matching queries born this frame: learnable new ones, then dense proposals."""
        return self.num_queries + self.num_proposals

    @property
    def stride(self) -> int:
        """Total downsampling of the image encoder (the stem's 4 times the stages')."""
        out = 4
        for s in self.stage_strides:
            out *= s
        return out

    @property
    def traj_times(self) -> tuple[float, ...]:
        return tuple(self.traj_step_s * (i + 1) for i in range(self.traj_steps))

    @property
    def traj_horizon_s(self) -> float:
        return self.traj_step_s * self.traj_steps

    # -- JSON
    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModelConfig:
        """From a mapping; the recipe's keys of a flat (pre-split) config are ignored."""
        model, _ = _split_keys(data)
        unknown = unknown_fields(cls, model)
        if unknown:
            raise ValueError(f"unknown ModelConfig fields: {unknown}")
        return cls(**model)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> ModelConfig:
        return cls.from_dict(json.loads(text))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json() + "\n")

    @classmethod
    def load(cls, path: str | Path) -> ModelConfig:
        return cls.from_json(Path(path).read_text())


MODE_TARGETS = ("anchor", "nearest")


@dataclass
class RecipeConfig:
    """The training recipe of a LASP network: targets, query denoising, matching and loss.

    Read by the training loop (targets), `LASPDetector` in training mode (denoising,
    `traj_train_topk`, `detach_memory`), `LASPCriterion` (loss and matching) and
    `make_denoising`. None of it builds a module or changes an inference output.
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

    # -- the forward pass in training mode (LASPDetector; ignored in eval mode)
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
        _, recipe = _split_keys(data)
        return cls(**recipe)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> RecipeConfig:
        return cls.from_dict(json.loads(text))


RECIPE_FIELDS = frozenset(f.name for f in fields(RecipeConfig))
assert not RECIPE_FIELDS & {f.name for f in fields(ModelConfig)}, "a field in both configs"


def _split_keys(data: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(model keys, recipe keys) of a config mapping, either form."""
    if not isinstance(data, Mapping):
        raise ValueError("a model config must be a mapping")
    model = {k: v for k, v in data.items() if k not in RECIPE_FIELDS}
    recipe = {k: v for k, v in data.items() if k in RECIPE_FIELDS}
    return model, recipe


def split_config(data: Mapping[str, Any], recipe: Mapping[str, Any] | None = None
                 ) -> tuple[ModelConfig, RecipeConfig]:
    """A model config mapping of either form (+ a separate recipe mapping) -> both configs.

    A flat mapping (configs and checkpoints written before the split) has the recipe's
    keys among the model's: they move to the recipe. A key given both there and in
    `recipe` is an error (ValueError), as is a key of neither config.
    """
    model, flat = _split_keys(data)
    recipe = dict(recipe or {})
    twice = sorted(set(flat) & set(recipe))
    if twice:
        raise ValueError(f"recipe fields given both in the model config and the recipe: {twice}")
    return ModelConfig.from_dict(model), RecipeConfig.from_dict(flat | recipe)


def tiny_config(**overrides: object) -> ModelConfig:
    """A few-hundred-kB model for tests and smoke runs (160x90 images)."""
    base = dict(
        image_height=90, image_width=160, stem_channels=8, stage_channels=(16, 16, 24, 32),
        stage_blocks=(1, 1, 1, 1), depth_bins=4, embed_dims=32, num_heads=2, ffn_dims=64,
        num_layers=2, num_queries=24, memory_len=32, memory_topk=8, num_propagated=8,
        ode_state_dims=16, ode_bases=2, traj_layers=2, traj_topk=10,
    )
    base.update(overrides)
    return ModelConfig(**base)


def tiny_recipe(**overrides: object) -> RecipeConfig:
    """The recipe tests and smoke runs train `tiny_config` models with (2 denoising groups)."""
    base: dict[str, object] = dict(dn_groups=2)
    base.update(overrides)
    return RecipeConfig(**base)
