"""Training and offline evaluation of the LASP model (`lasp train`, `lasp eval`).

Everything of how the network (shared/model/) is trained lives here: `recipe` is the
RecipeConfig (targets, denoising, matching, loss weights), `denoising` draws the
denoising queries and runs the training-mode forward pass (`forward_clip`), `matching`
(on `assignment`'s solver) pairs queries with ground truth, `losses` is LASPCriterion.
`sampling` draws clips with latency-jittered intervals, `streaming` walks scene
segments, `config` is the run's TrainConfig, `loop` trains with resumable checkpoints,
`class_balance` weighs rare classes, `evaluate` scores a model at regular and
irregular intervals with the scorer's own metric code, `diagnostics` what its memory
contributes.
"""

from .config import TrainConfig, TrainConfigError
from .recipe import RecipeConfig, split_config, tiny_recipe
from .sampling import Clip, ClipSampler, IntervalConfig, frame_period_ms, step_rng

__all__ = [
    "Clip",
    "ClipSampler",
    "IntervalConfig",
    "RecipeConfig",
    "TrainConfig",
    "TrainConfigError",
    "frame_period_ms",
    "split_config",
    "step_rng",
    "tiny_recipe",
]
