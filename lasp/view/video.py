"""The BEV video of one scene: a frame per query time, played at the run's query rate.

MP4 through OpenCV's `mp4v` writer (in the opencv-python wheels); frames are drawn and
written one at a time, so a long scene needs no more memory than a short one.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from lasp.shared.messages import Tick

from .bev import BevLayout, draw_frame
from .errors import ViewError
from .scored import QueryState


def query_fps(queries: list[Tick]) -> float:
    """Frames per second of real time: one over the median query period of the scene(s)."""
    t = np.array([q.t for q in queries], np.int64)
    steps = np.diff(t)
    steps = steps[steps > 0]
    return float(1e6 / np.median(steps)) if len(steps) else 12.0


def write_video(states: Iterable[QueryState], path: Path, methods: list[str],
                layout: BevLayout, fps: float) -> int:
    """Write the BEV video of `states` (one scene) to `path`; the number of frames."""
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, layout.size)
    if not writer.isOpened():
        raise ViewError(f"{path}: OpenCV cannot write MP4 (mp4v) here")
    n, t0 = 0, None
    try:
        for st in states:
            t0 = st.tick.t if t0 is None else t0
            writer.write(draw_frame(st, methods, layout, t0))
            n += 1
    finally:
        writer.release()
    return n
