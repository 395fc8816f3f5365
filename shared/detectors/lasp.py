"""The `lasp` detector: the LASP model streaming over the frames the worker takes.

The memory queue is kept across frames (so history is integrated over the
irregular intervals a busy worker produces) and cleared at a scene change: the
worker calls `reset()`, and a frame from another scene or earlier in time clears
it too, so a missed reset cannot leak one scene's objects into the next. torch is
imported when the plugin is built, not when this module is.
"""

from __future__ import annotations

import os
from typing import Any

from ..boxes import Boxes
from .base import FrameInput


def affinity_cpus() -> int:
    """The CPUs this process may run on (its affinity), at least 1."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return 1


class LaspPlugin:
    """Global-frame boxes with multimodal trajectories from a LASP checkpoint.

    `precision` "bf16" is the accelerated setting: the same checkpoint under bf16
    autocast (AMX / AVX-512-bf16 kernels where the CPU has them).
    """

    name = "lasp"

    def __init__(
        self,
        checkpoint: str,
        threads: int | str | None = None,
        score_threshold: float | str = 0.05,
        max_boxes: int | str | None = None,
        device: str = "cpu",
        precision: str = "fp32",
    ) -> None:
        import torch

        from ..model import load_checkpoint
        from ..model.precision import check_precision

        self.precision = check_precision(precision or "fp32")
        self.threads = max(1, int(threads)) if threads else affinity_cpus()
        torch.set_num_threads(self.threads)
        try:
            self.model, self.extra = load_checkpoint(checkpoint, map_location=device)
        except FileNotFoundError:
            raise ValueError(f"{checkpoint}: no such LASP checkpoint") from None
        self.path = checkpoint
        self.device = device
        self.score_threshold = float(score_threshold)
        self.max_boxes = int(max_boxes) if max_boxes else None
        self.memory: Any = None
        self._last: tuple[str, int] | None = None  # (scene, timestamp) of the previous frame

    @property
    def description(self) -> str:
        """For the report: the model, its temporal alignment and the checkpoint file."""
        return f"LASP ({self.model.cfg.temporal}, {self.precision}, {self.path})"

    def reset(self) -> None:
        self.memory = None
        self._last = None

    def detect(self, frame: FrameInput) -> Boxes:
        from ..model import decode_boxes, make_batch

        if self._last is not None and (
            frame.scene != self._last[0] or frame.timestamp <= self._last[1]
        ):
            self.reset()
        batch = make_batch([frame], self.model.cfg).to(self.device)
        out, self.memory = self.model.step(batch, self.memory, self.precision)
        self._last = (frame.scene, frame.timestamp)
        return decode_boxes(out, self.model.cfg.traj_times, score_threshold=self.score_threshold,
                            max_boxes=self.max_boxes, motion_gate=self.model.cfg.motion_gate)
