"""Checkpoints: weights + config and recipe (JSON) + intention points + format version.

Loading needs nothing but the file: the config rebuilds the network, and the
intention points (computed from a training split) come back with it. `config` is
the ModelConfig, `recipe` the RecipeConfig the network was trained with (the
model's `recipe`). A checkpoint written before the split has no `recipe`: its
`config` is flat, the recipe's fields among the model's, and loads all the same
(`split_config`); the format version did not change.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .config import ModelConfig, RecipeConfig, split_config
from .detector import LASPDetector

CHECKPOINT_VERSION = 1


def save_checkpoint(path: str | Path, model: LASPDetector, extra: dict[str, Any] | None = None,
                    half: bool = False) -> None:
    """Write atomically (temp file then rename); `extra` holds e.g. step, optimiser state.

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
        "recipe": model.recipe.to_json(),
        "intention_points": torch.from_numpy(model.intention_points),
        "state_dict": {k: stored(v) for k, v in model.state_dict().items()},
        "extra": extra or {},
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu"
                    ) -> tuple[LASPDetector, dict[str, Any]]:
    """(model in eval mode, with its `recipe`; extra). Refuses an unknown version."""
    payload = torch.load(Path(path), map_location=map_location, weights_only=True)
    version = payload.get("version")
    if version != CHECKPOINT_VERSION:
        raise ValueError(f"{path}: checkpoint version {version}, expected {CHECKPOINT_VERSION}")
    cfg, recipe = checkpoint_configs(payload)
    points = np.asarray(payload["intention_points"].numpy(), np.float32)
    model = LASPDetector(cfg, intention_points=points, recipe=recipe)
    state = {k: v.float() if v.dtype == torch.float16 else v
             for k, v in payload["state_dict"].items()}
    model.load_state_dict(state)
    model.set_intention_points(points)  # exact, whatever precision the weights were kept in
    model.to(map_location)
    model.eval()
    return model, payload["extra"]


def checkpoint_configs(payload: dict[str, Any]) -> tuple[ModelConfig, RecipeConfig]:
    """The (ModelConfig, RecipeConfig) of a loaded checkpoint payload, either form."""
    if "recipe" in payload:
        return ModelConfig.from_json(payload["config"]), RecipeConfig.from_json(payload["recipe"])
    return split_config(json.loads(payload["config"]))  # flat: written before the split
