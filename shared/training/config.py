"""`TrainConfig`: one file describes a training run (model, recipe, data, clips, optimiser,
budget).

JSON or YAML (by suffix). The model is given inline (a ModelConfig dict) or as a
path to a ModelConfig JSON, relative to the config file; the recipe (loss, matching,
denoising, targets: a RecipeConfig dict) inline as `recipe`. Configs written before
the split keep the recipe's keys inside `model` (so do their ModelConfig files):
they move to the recipe, silently; a key given in both places is an error.
Unknown keys are an error, so a typo never silently trains the default.

A config may extend another and list only what differs (`"extends": "other.json"`,
relative to its own folder): `read_document` resolves the chain, merging `model`,
`recipe` and `intervals` key by key; a cycle or a missing parent is an error.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from ..config_fields import unknown_fields
from ..model.config import ModelConfig
from ..model.precision import TRAIN_PRECISIONS
from .recipe import RECIPE_FIELDS, RecipeConfig, split_config
from .sampling import IntervalConfig


class TrainConfigError(ValueError):
    """A training config that cannot be read or holds bad values."""


EXTENDS = "extends"
# the mappings a child config merges into its parent's key by key (deeply); any other key
# it gives replaces the parent's value whole
MERGED = ("model", "recipe", "intervals")


@dataclass
class TrainConfig:
    model: ModelConfig = field(default_factory=ModelConfig)  # the network
    recipe: RecipeConfig = field(default_factory=RecipeConfig)  # how it is trained
    data: str | None = None  # dataroot (the command line's --data wins)
    split: str = "train"  # split the clips and intention points come from
    clip_len: int = 3  # frames per clip (memory starts empty per clip); streaming: per step
    # stream through scene segments (shared/training/streaming.py): each item's memory is
    # carried from step to step (detached between steps) and reset at a segment's start;
    # clip_len frames a step go through the memory with gradients if detach_memory is off
    stream: bool = False
    segments_per_scene: int = 6  # the paper's "each video divided into 6 segments"
    intervals: IntervalConfig = field(default_factory=IntervalConfig)
    steps: int = 1000  # optimiser steps
    batch_size: int = 1  # clips per step
    lr: float = 4e-4  # AdamW
    # AdamW's eps: a gradient far below it moves its weight by lr * g / eps, not by ~lr
    # (a gradient that is zero in exact arithmetic, such as an attention key's bias, is
    # float rounding noise that the default 1e-8 turns into lr-sized steps)
    adam_eps: float = 1e-8
    weight_decay: float = 0.01
    warmup_steps: int = 50  # linear warmup, then cosine to min_lr_ratio * lr
    min_lr_ratio: float = 0.01
    grad_clip: float = 35.0  # max gradient norm
    checkpoint_every: int = 100  # steps between checkpoint_last.pt writes
    seed: int = 0
    threads: int = 2  # torch.set_num_threads
    intention_stride: int = 1  # frame stride of the k-means over the training split
    # forward-pass precision: "fp32", "bf16" autocast (weights, optimiser, loss stay fp32),
    # or "fp16" autocast with a scaled loss (GradScaler; GPUs without bf16)
    precision: str = "fp32"
    # > 0: per-class loss weights (median / count) ** class_balance from the split's
    # annotation counts, written into the recipe (shared/training/class_balance.py)
    class_balance: float = 0.0
    # batch norm in the image encoder fixed at its running statistics (Backbone.
    # freeze_batch_norm): for stages that start from trained weights
    frozen_bn: bool = False
    # where the model trains: "cpu", "cuda" / "cuda:N", or "auto" (a CUDA GPU if one is
    # usable, else the CPU); data loading and checkpoints stay on the CPU either way
    device: str = "cpu"
    # > 0: stop after the step that ends past this many seconds of the run (the schedule
    # stays that of `steps`; model.pt is written at the step reached): a fixed device slot
    time_budget_s: float = 0.0
    # data-loader worker processes decoding images and building targets ahead of the step
    # (shared/training/loader.py; 0: in the training process), `prefetch` steps each
    workers: int = 0
    prefetch: int = 2
    # draw each batch item's denoising noise from a generator seeded by (seed, step, frame,
    # item): a batch split over data-parallel processes then trains exactly as in one
    # process (off: torch's own generator, as runs before data-parallel training drew it)
    per_item_noise: bool = False
    # an ImageNet ResNet-50 state dict in torchvision's layout for a new run's encoder
    # (model.backbone "resnet50"; the command line's --backbone-weights wins)
    backbone_weights: str | None = None

    def __post_init__(self) -> None:
        problems = []
        if self.clip_len < 1:
            problems.append("clip_len must be >= 1")
        if self.segments_per_scene < 1:
            problems.append("segments_per_scene must be >= 1")
        if self.stream and self.recipe.forecast:
            problems.append("stream: forecasting targets are drawn per clip; train them with "
                            "stream false")
        if self.steps < 1 or self.batch_size < 1:
            problems.append("steps and batch_size must be >= 1")
        if self.lr <= 0 or self.weight_decay < 0 or self.grad_clip <= 0 or self.adam_eps <= 0:
            problems.append("lr, adam_eps and grad_clip must be > 0 and weight_decay >= 0")
        if self.warmup_steps < 0 or not 0 <= self.min_lr_ratio <= 1:
            problems.append("warmup_steps must be >= 0 and min_lr_ratio in [0, 1]")
        if self.workers < 0 or self.prefetch < 1:
            problems.append("workers must be >= 0 and prefetch >= 1")
        if self.checkpoint_every < 1 or self.threads < 1 or self.intention_stride < 1:
            problems.append("checkpoint_every, threads and intention_stride must be >= 1")
        if not isinstance(self.device, str) or not (
                self.device in ("cpu", "auto", "cuda") or self.device.startswith("cuda:")):
            problems.append(f"device must be cpu, cuda, cuda:N or auto, not {self.device!r}")
        if not self.time_budget_s >= 0:
            problems.append("time_budget_s must be >= 0")
        if not 0 <= self.class_balance <= 1:
            problems.append("class_balance must be in [0, 1]")
        if self.precision not in TRAIN_PRECISIONS:
            problems.append(f"precision must be one of {TRAIN_PRECISIONS}")
        try:
            self.recipe.check(self.model)
        except ValueError as exc:
            problems.append(str(exc))
        if problems:
            raise TrainConfigError("; ".join(problems))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        out["model"] = self.model.to_dict()
        out["recipe"] = self.recipe.to_dict()
        out["intervals"] = self.intervals.to_dict()
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any], base: Path | None = None) -> TrainConfig:
        """From a mapping; a string `model` is a ModelConfig JSON path (relative to `base`).

        Either form: the recipe's keys inside `model` (a config written before the
        split) join `recipe`.
        """
        if not isinstance(data, dict):
            raise TrainConfigError("a training config must be a mapping")
        if EXTENDS in data:
            raise TrainConfigError(f"{EXTENDS} names a file: read the config with "
                                   "TrainConfig.load (or read_document)")
        unknown = unknown_fields(cls, data)
        if unknown:
            raise TrainConfigError(f"unknown training config keys: {unknown}")
        kw = dict(data)
        try:
            model = kw.get("model", {})
            if isinstance(model, str):
                path = Path(model)
                if base is not None and not path.is_absolute():
                    path = base / path
                model = json.loads(path.read_text())
            recipe = kw.get("recipe", {})
            if not isinstance(model, dict) or not isinstance(recipe, dict):
                # anything else went on to fail as an AttributeError (the fuzzer's)
                raise TrainConfigError("model (a mapping or a ModelConfig file) and recipe "
                                       "(a mapping) must be mappings")
            kw["model"], kw["recipe"] = split_config(model, recipe)
            kw["intervals"] = IntervalConfig.from_dict(kw.get("intervals", {}))
            return cls(**kw)
        except TrainConfigError:
            raise
        except (OSError, TypeError, ValueError, ArithmeticError) as exc:
            # ArithmeticError: a config's checks divide and compare numbers it was given
            # (num_heads 0, 10**400: ZeroDivisionError, OverflowError; the fuzzer's)
            raise TrainConfigError(str(exc).splitlines()[0]
                                   if str(exc) else type(exc).__name__) from None

    @classmethod
    def from_json(cls, text: str) -> TrainConfig:
        return cls.from_dict(json.loads(text))

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        """The config a file describes, its `extends` chain resolved (`read_document`)."""
        path = Path(path)
        data = read_document(path)  # its errors name the file they are about
        try:
            return cls.from_dict(data, base=path.parent)
        except TrainConfigError as exc:
            raise TrainConfigError(f"{path}: {exc}") from None

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json() + "\n")


def read_document(path: str | Path) -> dict[str, Any]:
    """The mapping a config file describes, its `extends` chain resolved.

    `"extends": "other.json"` (relative to the file's own folder; JSON or YAML) takes
    that config and lays this file's keys over it: `model`, `recipe` and `intervals`
    are merged key by key (deeply, so `model.extra` too), every other key replaces the
    parent's. To go back to a default, give it. A string `model` (a ModelConfig file,
    relative to the file that names it) is read in, and recipe keys written inside
    `model` (the flat form of before the split) join `recipe` file by file, so a child
    may override a flat parent's recipe key in either place. A cycle or a missing
    parent is a TrainConfigError.
    """
    return _resolve(Path(path), ())


def _parse(path: Path) -> Any:
    try:
        text = path.read_text()
    except OSError as exc:
        raise TrainConfigError(f"{path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:  # the fuzzer's (tests/test_fuzz.py): was a traceback
        raise TrainConfigError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})"
                               ) from None
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            # libyaml's loader where built in: it refuses nesting beyond 1000 levels at
            # once, where the pure-Python one took seconds to reach a RecursionError
            loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
            return yaml.load(text, Loader=loader) or {}
        return json.loads(text)
    except Exception as exc:  # JSON and YAML parse errors, one line either way
        raise TrainConfigError(f"{path}: cannot parse: {str(exc).splitlines()[0]}") from None


def _resolve(path: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    """`path`'s mapping over its parents'; `chain` holds the files that extend it."""
    data = _parse(path)
    if not isinstance(data, dict):
        raise TrainConfigError(f"{path}: a training config must be a mapping")
    doc = _split_form(dict(data), path)
    parent = doc.pop(EXTENDS, None)
    if parent is None:
        return doc
    if not isinstance(parent, str) or not parent:
        raise TrainConfigError(f"{path}: extends must be a file name, not {parent!r}")
    source = path.parent / parent
    if not source.is_file():
        raise TrainConfigError(f"{path}: extends {parent}: no such file {source}")
    chain = (*chain, path.resolve())
    if source.resolve() in chain:
        loop = chain[chain.index(source.resolve()):]
        names = " -> ".join(p.name for p in (*loop, source))
        raise TrainConfigError(f"{path}: extends {parent}: a cycle ({names})")
    return _merge(_resolve(source, chain), doc)


def _split_form(doc: dict[str, Any], path: Path) -> dict[str, Any]:
    """One file's mapping with a string `model` read in and its recipe keys moved out."""
    model = doc.get("model")
    if isinstance(model, str):
        source = Path(model) if Path(model).is_absolute() else path.parent / model
        model = _parse(source)
        if not isinstance(model, dict):
            raise TrainConfigError(f"{source}: a model config must be a mapping")
        doc["model"] = model
    if isinstance(model, dict):
        recipe = doc.get("recipe", {})
        flat = {k: v for k, v in model.items() if k in RECIPE_FIELDS}
        if flat and isinstance(recipe, dict):
            twice = sorted(set(flat) & set(recipe))
            if twice:
                raise TrainConfigError(f"{path}: recipe fields given both in the model config "
                                       f"and the recipe: {twice}")
            doc["model"] = {k: v for k, v in model.items() if k not in RECIPE_FIELDS}
            doc["recipe"] = flat | recipe
    return doc


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if key in MERGED and isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep(out[key], value)
        else:
            out[key] = value
    return out


def _deep(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        out[key] = (_deep(out[key], value) if isinstance(value, dict)
                    and isinstance(out.get(key), dict) else value)
    return out
