"""Training and offline evaluation of the LASP model (`lasp train`, `lasp eval`).

`sampling` draws clips with latency-jittered intervals, `config` is the run's
TrainConfig, `loop` trains with resumable checkpoints, `evaluate` scores a model
at regular and irregular intervals with the scorer's own metric code.
"""

from .config import TrainConfig, TrainConfigError
from .sampling import Clip, ClipSampler, IntervalConfig, frame_period_ms, step_rng

__all__ = [
    "Clip",
    "ClipSampler",
    "IntervalConfig",
    "TrainConfig",
    "TrainConfigError",
    "frame_period_ms",
    "step_rng",
]
