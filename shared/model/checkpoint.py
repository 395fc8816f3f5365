"""Checkpoints: weights + config and recipe (JSON) + intention points + format version.

Loading needs nothing but the file: the config rebuilds the network, and the
intention points (computed from a training split) come back with it. `config` is
the ModelConfig; `recipe` the training recipe the network was trained with, a
mapping the network carries unread (`Checkpoint.recipe`; shared/training/recipe.py's
RecipeConfig reads it). A checkpoint written before the split has no `recipe`: its
`config` is flat, the recipe's fields among the model's, and loads all the same
(`ModelConfig.split`: the keys that are not the network's are its recipe); the
format version did not change.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .config import ModelConfig
from .detector import LASPDetector

CHECKPOINT_VERSION = 1


@dataclass
class Checkpoint:
    """A loaded checkpoint: the network, the recipe it was trained with, the writer's extra."""

    model: LASPDetector  # eval mode, intention points restored
    recipe: dict[str, Any]  # the training recipe's fields as stored ({}: none stored)
    extra: dict[str, Any]


def save_checkpoint(path: str | Path, model: LASPDetector, extra: dict[str, Any] | None = None,
                    half: bool = False, recipe: Mapping[str, Any] | None = None) -> None:
    """Write atomically (temp file then rename); `extra` holds e.g. step, optimiser state,
    `recipe` the training recipe's fields (a RecipeConfig's `to_dict()`), stored beside
    the config.

    `half` stores floating weights as float16 (half the file, for shipping; the
    loaded model is float32 again, with weights rounded to float16 precision).
    """
    path = Path(path)

    def stored(v: torch.Tensor) -> torch.Tensor:
        v = v.detach().cpu()
        return v.half() if half and v.is_floating_point() else v

    payload = {
        "version": CHECKPOINT_VERSION,
        "config": model.cfg.to_json(),
        "recipe": json.dumps(dict(recipe or {}), indent=1, sort_keys=True),
        "intention_points": torch.from_numpy(model.intention_points),
        "state_dict": {k: stored(v) for k, v in model.state_dict().items()},
        "extra": extra or {},
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> Checkpoint:
    """The network (eval mode), its recipe and extra. Refuses an unknown version."""
    payload = torch.load(Path(path), map_location=map_location, weights_only=True)
    version = payload.get("version")
    if version != CHECKPOINT_VERSION:
        raise ValueError(f"{path}: checkpoint version {version}, expected {CHECKPOINT_VERSION}")
    cfg, recipe = checkpoint_configs(payload)
    points = np.asarray(payload["intention_points"].numpy(), np.float32)
    model = LASPDetector(cfg, intention_points=points)
    state = {k: v.float() if v.dtype == torch.float16 else v
             for k, v in payload["state_dict"].items()}
    model.load_state_dict(state)
    model.set_intention_points(points)  # exact, whatever precision the weights were kept in
    model.to(map_location)
    model.eval()
    return Checkpoint(model, recipe, payload["extra"])


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu"
                    ) -> tuple[LASPDetector, dict[str, Any]]:
    """(model in eval mode, extra): `read_checkpoint` without the recipe."""
    ck = read_checkpoint(path, map_location)
    return ck.model, ck.extra


def checkpoint_configs(payload: dict[str, Any]) -> tuple[ModelConfig, dict[str, Any]]:
    """The (ModelConfig, recipe mapping) of a loaded checkpoint payload, either form."""
    if "recipe" in payload:
        return ModelConfig.from_json(payload["config"]), json.loads(payload["recipe"])
    return ModelConfig.split(json.loads(payload["config"]))  # flat: written before the split
