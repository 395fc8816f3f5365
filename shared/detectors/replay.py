"""The `replay` detector: serves a precomputed nuScenes results file, so any external detector
can be benchmarked. Per-frame runtimes (ms) in the file's meta are spent as busy compute, so a
CPU throttle stretches them as it would a real model."""

from __future__ import annotations

import time

import numpy as np

from ..boxes import Boxes
from ..metrics.results_io import load_results
from .base import FrameInput


class ReplayPlugin:
    """Boxes of the frame's sample token (or its CAM_FRONT sample_data token for sweeps)."""

    name = "replay"

    def __init__(self, results: str, runtime_scale: float = 1.0) -> None:
        res = load_results(results)
        self.path = results
        self.boxes = dict(zip(res.tokens, res.boxes, strict=True))
        self.meta = res.meta
        self.runtime_ms: dict[str, float] = {
            k: float(v) for k, v in (res.meta.get("runtime_ms") or {}).items()
        }
        self.runtime_scale = runtime_scale
        self.missing = 0

    @property
    def description(self) -> str:
        """For the report: what the replayed file holds (its meta `source`) and where it is."""
        source = self.meta.get("source")
        return f"replay of {source}" if source else f"replay of {self.path}"

    def reset(self) -> None:
        pass

    def detect(self, frame: FrameInput) -> Boxes:
        # the replayer sends the CAM_FRONT sample_data token as a sweep's sample_token
        boxes = self.boxes.get(frame.sample_token)
        if boxes is None:
            self.missing += 1
            return Boxes.empty()
        ms = self.runtime_ms.get(frame.sample_token, 0.0) * self.runtime_scale
        if ms > 0:
            _busy(ms / 1e3)
        return boxes


def _busy(seconds: float) -> None:
    """Spend CPU (not sleep) for `seconds` of CPU time, so CFS quotas slow it like compute."""
    start = time.process_time()
    x = np.ones(64)
    while time.process_time() - start < seconds:
        x = x * 1.0000001
