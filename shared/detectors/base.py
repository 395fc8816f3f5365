"""The detector plugin interface: a frame in, boxes in the global frame out.

A plugin is built by name from the registry (`make_detector`), gets `reset()` at
every scene change and `detect(frame)` for each frame the worker takes. It may
return multimodal trajectories with its boxes.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ..boxes import Boxes
from ..images import decode_jpeg


@dataclass(frozen=True)
class CameraInput:
    channel: str
    jpeg: bytes
    intrinsic: np.ndarray  # (3, 3)
    sensor_to_ego: np.ndarray  # (4, 4)
    ego_to_global: np.ndarray  # (4, 4)

    def image(self) -> np.ndarray:
        """Decoded BGR image; decoding is left to the plugin, which may not need pixels."""
        img = decode_jpeg(self.jpeg)
        if img is None:
            raise ValueError(f"{self.channel}: frame carries an undecodable JPEG")
        return img


@dataclass(frozen=True)
class FrameInput:
    scene: str
    index: int
    timestamp: int  # us, data time of the frame
    sample_token: str
    cameras: tuple[CameraInput, ...]
    extra: dict = field(default_factory=dict)


@runtime_checkable
class Detector(Protocol):
    """A plugin of the detector worker; it may also have a `description` (for the report)."""

    name: str

    def reset(self) -> None: ...

    def detect(self, frame: FrameInput) -> Boxes: ...


_REGISTRY: dict[str, Callable[..., Detector]] = {}


def register_detector(name: str) -> Callable[[Callable[..., Detector]], Callable[..., Detector]]:
    def deco(factory: Callable[..., Detector]) -> Callable[..., Detector]:
        _REGISTRY[name] = factory
        return factory

    return deco


def make_detector(name: str, **options: object) -> Detector:
    """A detector plugin by name (`lasp`, `replay`)."""
    from . import lasp, replay  # noqa: F401  (register themselves; lasp imports torch lazily)

    if name not in _REGISTRY:
        raise ValueError(f"unknown detector {name!r}; known: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name](**options)


def detector_accepts(name: str, option: str) -> bool:
    """Whether plugin `name` takes keyword option `option` (or any keyword)."""
    from . import lasp, replay  # noqa: F401

    factory = _REGISTRY.get(name)
    if factory is None:
        return False
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):
        return False
    named = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return any(
        (p.name == option and p.kind in named) or p.kind is inspect.Parameter.VAR_KEYWORD
        for p in params
    )


def available_detectors() -> list[str]:
    from . import lasp, replay  # noqa: F401

    return sorted(_REGISTRY)
