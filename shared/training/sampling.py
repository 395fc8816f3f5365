"""Training clips: T frames of one scene, spaced by gaps drawn around a latency.

A streaming detector never sees consecutive sweeps: it takes the newest frame
whenever it is free, so the interval between the frames it sees is its own
latency, jittered. Training clips imitate that (the paper's random perturbation
of the frame interval): each gap is k sweeps, k = round(latency / frame period)
with the latency drawn from a lognormal around `latency_ms` or from a platform
profile. Clips never cross a scene boundary, and sampling is a pure function of
the seed so a resumed run draws the very clips it would have drawn.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from ..config_fields import unknown_fields
from ..data.frames import Frame
from ..data.reader import Dataset
from ..profiles import LatencyProfile, load_profile


@dataclass(frozen=True)
class IntervalConfig:
    """How far apart (in sweeps) consecutive clip frames are."""

    latency_ms: float = 180.0  # median latency the gaps are drawn around
    sigma: float = 0.3  # lognormal spread of that latency (0: fixed gap)
    profile: str | None = None  # draw latencies from a platform profile instead (e.g. "orin")
    frame_ms: float | None = None  # sweep period; None: measured from the data (83 ms at 12 Hz)
    min_gap: int = 1
    # None: as long as the latencies drawn get (the profile's max_ms, or three sigma above the
    # lognormal's median), so a profile's slowest frames become gaps as they would be streamed
    max_gap: int | None = 6

    def __post_init__(self) -> None:
        if self.latency_ms <= 0 or self.sigma < 0:
            raise ValueError("intervals need latency_ms > 0 and sigma >= 0")
        if self.min_gap < 1 or (self.max_gap is not None and self.max_gap < self.min_gap):
            raise ValueError("intervals need 1 <= min_gap <= max_gap")

    @classmethod
    def from_dict(cls, data: dict) -> IntervalConfig:
        unknown = unknown_fields(cls, data)
        if unknown:
            raise ValueError(f"unknown intervals fields: {unknown}")
        return cls(**data)

    def to_dict(self) -> dict:
        return asdict(self)

    def draw_latency_ms(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.profile:
            return np.asarray(_profile(self.profile).sample_ms(rng, n), np.float64)
        return self.latency_ms * np.exp(self.sigma * rng.standard_normal(n))

    def longest_gap(self, frame_ms: float) -> int:
        """The largest gap in sweeps a clip may have: `max_gap`, or where None the longest
        latency the distribution draws (a profile's max_ms; 3 sigma over a lognormal)."""
        if self.max_gap is not None:
            return self.max_gap
        if self.profile:
            longest_ms = _profile(self.profile).max_ms
        else:
            longest_ms = self.latency_ms * float(np.exp(3.0 * self.sigma))
        return max(self.min_gap, int(np.rint(longest_ms / frame_ms)))

    def draw_gaps(self, rng: np.random.Generator, n: int, frame_ms: float) -> np.ndarray:
        """n gaps in sweeps: the drawn latencies rounded to whole sweeps, clipped."""
        k = np.rint(self.draw_latency_ms(rng, n) / frame_ms).astype(np.int64)
        return np.clip(k, self.min_gap, self.longest_gap(frame_ms))


@functools.cache
def _profile(name: str) -> LatencyProfile:
    """A platform profile, read once per process: every clip draws its gaps from it."""
    return load_profile(name)


def frame_period_ms(ds: Dataset) -> float:
    """Median sweep period of the dataset (ms)."""
    diffs = [np.diff([f.timestamp for f in s.frames]) for s in ds.scenes if len(s.frames) > 1]
    if not diffs:
        raise ValueError(f"{ds.root}: no scene has two frames; cannot sample clips")
    return float(np.median(np.concatenate(diffs))) / 1e3


@dataclass(frozen=True)
class Clip:
    """Input frames (time order, one scene) and the frames whose labels supervise each."""

    frames: tuple[Frame, ...]
    labels: tuple[Frame, ...]  # == frames unless forecasting

    @property
    def gaps(self) -> np.ndarray:
        return np.diff([f.index for f in self.frames])


class ClipSampler:
    """Draws clips of `clip_len` frames from a dataset (usually its train split).

    With `forecast`, frame t is supervised with the labels of the frame at t + tau:
    `forecast_tau_s` > 0 picks the sweep nearest that time (clamped to the scene's
    end); 0 uses the clip's own interval, i.e. the next clip frame (the last frame
    looks one more drawn gap ahead).
    """

    def __init__(
        self,
        ds: Dataset,
        clip_len: int,
        intervals: IntervalConfig,
        forecast: bool = False,
        forecast_tau_s: float = 0.0,
    ) -> None:
        if clip_len < 1:
            raise ValueError("clip_len must be at least 1")
        self.ds = ds
        self.clip_len = clip_len
        self.intervals = intervals
        self.forecast = forecast
        self.forecast_tau_s = forecast_tau_s
        self.frame_ms = intervals.frame_ms or frame_period_ms(ds)
        self.scenes = [s for s in ds.scenes if len(s.frames) >= 1]
        if not self.scenes:
            raise ValueError(f"{ds.root}: the selected split has no frames")
        longest = max(len(s.frames) for s in self.scenes)
        self.needed = clip_len + (1 if forecast and forecast_tau_s <= 0 else 0)
        if longest < self.needed:
            raise ValueError(
                f"{ds.root}: scenes hold at most {longest} frames, a clip needs {self.needed}"
            )

    def sample(self, rng: np.random.Generator) -> Clip:
        gaps = self.intervals.draw_gaps(rng, self.needed - 1, self.frame_ms)
        # scenes long enough for these gaps, weighted by their number of start positions
        span = int(gaps.sum())
        starts = np.array([len(s.frames) - span for s in self.scenes])
        while starts.max() < 1:  # gaps too long for every scene: shorten the longest ones
            gaps[np.argmax(gaps)] -= 1
            span = int(gaps.sum())
            starts = np.array([len(s.frames) - span for s in self.scenes])
        weights = np.maximum(starts, 0).astype(np.float64)
        scene = self.scenes[int(rng.choice(len(self.scenes), p=weights / weights.sum()))]
        first = int(rng.integers(0, len(scene.frames) - span))
        idx = first + np.r_[0, np.cumsum(gaps)]
        frames = tuple(scene.frames[i] for i in idx)
        if not self.forecast:
            return Clip(frames[: self.clip_len], frames[: self.clip_len])
        if self.forecast_tau_s <= 0:
            return Clip(frames[: self.clip_len], frames[1:])
        times = np.array([f.timestamp for f in scene.frames])
        labels = tuple(
            scene.frames[int(np.argmin(np.abs(times - (f.timestamp + self.forecast_tau_s * 1e6))))]
            for f in frames
        )
        return Clip(frames, labels)

    def batch(self, rng: np.random.Generator, size: int) -> list[Clip]:
        return [self.sample(rng) for _ in range(size)]


def step_rng(seed: int, step: int) -> np.random.Generator:
    """The generator of one training step: clips depend on (seed, step) only, so resuming
    at step s draws exactly what an uninterrupted run would have."""
    return np.random.default_rng([int(seed), int(step)])


def clip_frames(clips: Sequence[Clip]) -> list[list[Frame]]:
    """Time-major frames of a batch of clips: [t][b]."""
    t = len(clips[0].frames)
    return [[c.frames[i] for c in clips] for i in range(t)]
