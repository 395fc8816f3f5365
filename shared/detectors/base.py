"""The detector plugin interface: a frame in, boxes in the global frame out.

A plugin is built by name from the registry (`registry.make_detector`), gets
`reset()` at every scene change and `detect(frame)` for each frame the worker
takes. It may return multimodal trajectories with its boxes.
"""

from __future__ import annotations

from dataclasses import dataclass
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


@runtime_checkable
class Detector(Protocol):
    """A plugin of the detector worker; it may also have a `description` (for the report)."""

    name: str

    def reset(self) -> None: ...

    def detect(self, frame: FrameInput) -> Boxes: ...
