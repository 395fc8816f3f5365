"""Each point's playback rate: the grid's fixed rate, or chosen from the host's compute.

`dilation: auto` measures the LASP model's per-frame compute on this host once per
checkpoint (lasp.experiment.dilation.host_compute_ms) and plays a point slower only
where its profile is faster than that compute; a stand-in detector (`replay`) computes
nothing and always plays in real time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

from lasp.shared.profiles import NO_PROFILE, load_profile

from .dilation import Dilation, choose_rate, host_compute_ms
from .grid import Grid, Point

SHIPPED_CHECKPOINT = Path(__file__).resolve().parents[2] / "deploy" / "models" / "lasp_small.pt"


def target_fps(profile_arg: str) -> float | None:
    """The frame rate a profile asks for: its published FPS, else 1000 / its median."""
    if profile_arg.lower() in NO_PROFILE:
        return None
    p = load_profile(profile_arg)
    return p.fps if p.fps else 1000.0 / p.median_ms


class Dilations:
    """The rate of every point of one grid, measuring each checkpoint's compute once."""

    def __init__(self, grid: Grid, progress: Callable[[str], None] = print) -> None:
        self.grid = grid
        self.progress = progress
        self._compute: dict[str, float] = {}

    def for_point(self, point: Point, env: dict[str, str]) -> Dilation:
        if self.grid.dilation != "auto":
            return Dilation(float(self.grid.dilation), None, math.nan)
        if env.get("LASP_RATE"):  # the file chose this point's rate itself
            return Dilation(float(env["LASP_RATE"]), None, math.nan)
        threads = max(1, math.ceil(point.cpus)) if point.cpus > 0 else 1
        return auto_dilation(point.profile_arg, env, threads, self._compute, self.progress)


def auto_dilation(
    profile_arg: str, env: dict[str, str], threads: int, compute_ms: dict[str, float],
    progress: Callable[[str], None] = print,
) -> Dilation:
    """The rate for a profile from the host's compute: the LASP checkpoint the compose
    variables `env` name (LASP_DETECTOR, LASP_CHECKPOINT, LASP_PRECISION) is timed once
    per file into `compute_ms`; no profile, or a stand-in detector, plays in real time."""
    if profile_arg.lower() in NO_PROFILE:
        return Dilation(1.0, None, math.nan)
    profile = load_profile(profile_arg)
    if env.get("LASP_DETECTOR", "lasp") != "lasp":
        return choose_rate(profile, None)  # a stand-in: no compute to dilate for
    ckpt = env.get("LASP_CHECKPOINT") or str(SHIPPED_CHECKPOINT)
    if ckpt not in compute_ms:
        compute_ms[ckpt] = host_compute_ms(ckpt, threads, env.get("LASP_PRECISION", "fp32"))
        progress(f"host compute of {Path(ckpt).name}: p90 {compute_ms[ckpt]:.0f} ms a frame "
                 "(for the playback rate of faster profiles)")
    return choose_rate(profile, compute_ms[ckpt])
