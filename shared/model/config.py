"""`ModelConfig`: the network, JSON-serialisable.

It holds what builds the network and decodes its outputs: every size, layer
count, switch and range a checkpoint needs to rebuild exactly the network a
training run produced. How it is trained (loss weights, matching costs, query
denoising, the training-time switches of the forward pass, the targets) is the
training recipe, `RecipeConfig` of shared/training/recipe.py; a checkpoint stores
both (shared/model/checkpoint.py), and nothing of the recipe builds a module or
changes an inference output.

Configs written before the split are flat: one mapping with the recipe's keys
among the network's. `ModelConfig.split` takes the network's keys out of such a
mapping and hands back the others untouched (the model knows nothing of the
recipe's fields); `split_config` of shared/training/recipe.py reads either form.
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
BACKBONES = ("small", "resnet50")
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

    # -- image encoder: "small" (ResNet-style: a /4 stem, then the stages below; total
    # stride 16) or "resnet50" (torchvision's ResNet-50 layout, its C4 and C5 fused to
    # stride 16 as StreamPETR's neck; the stem and stage fields below are then unused)
    backbone: str = "small"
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
        if self.backbone not in BACKBONES:
            raise ValueError(f"backbone must be one of {BACKBONES}, not {self.backbone!r}")
        if self.ode_form not in ODE_FORMS:
            raise ValueError(f"ode_form must be one of {ODE_FORMS}, not {self.ode_form!r}")
        if self.proposal_suppress_m < 0:
            raise ValueError("proposal_suppress_m must be >= 0")
        if self.temporal not in TEMPORAL_MODES:
            raise ValueError(f"temporal must be one of {TEMPORAL_MODES}, not {self.temporal!r}")
        if self.num_heads < 1 or self.embed_dims % self.num_heads:  # 0: ZeroDivisionError
            raise ValueError("num_heads must be >= 1 and divide embed_dims")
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
        """Total downsampling of the image encoder (the stem's 4 times the stages'; 16 for
        ResNet-50's fused C4/C5)."""
        if self.backbone == "resnet50":
            return 16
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
        """From a mapping of ModelConfig fields; any other key is an error (a flat config of
        before the recipe split: `split`, or shared/training/recipe.py's `split_config`)."""
        if not isinstance(data, Mapping):
            raise ValueError("a model config must be a mapping")
        unknown = unknown_fields(cls, data)
        if unknown:
            raise ValueError(f"unknown ModelConfig fields: {unknown}")
        return cls(**data)

    @classmethod
    def split(cls, data: Mapping[str, Any]) -> tuple[ModelConfig, dict[str, Any]]:
        """(the config of the network's keys of `data`, every other key untouched).

        A flat mapping (configs and checkpoints written before the recipe split) holds
        the training recipe's keys among the network's: they come back as the second
        part, for the training side to read.
        """
        if not isinstance(data, Mapping):
            raise ValueError("a model config must be a mapping")
        return (cls.from_dict({k: v for k, v in data.items() if k in MODEL_FIELDS}),
                {k: v for k, v in data.items() if k not in MODEL_FIELDS})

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


MODEL_FIELDS = frozenset(f.name for f in fields(ModelConfig))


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
