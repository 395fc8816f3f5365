"""Streaming training: each batch item walks a scene segment frame after frame.

Evaluation streams the memory over a whole scene (about 36 frames at Orin
intervals), so a model trained on fresh 4-frame clips never learns what an old
memory is worth. Here, as in StreamPETR's sequential mode and the paper ("each
video divided into 6 segments"), every scene is cut into `segments_per_scene`
contiguous segments; each batch item holds a cursor that moves through one
segment by gaps drawn from the interval distribution (the latency of the
detector being imitated), and the training loop carries the model's memory from
step to step. When a cursor leaves its segment it draws a new one and flags a
reset: the memory of that item is forgotten before the segment's first frame.

The cursors are the whole state. The draws of step s come from `step_rng(seed, s)`,
so a run resumed from a checkpoint that saved `state_dict()` walks exactly the frames
an unbroken run would.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from ..data.frames import Frame
from ..data.reader import Dataset
from .sampling import IntervalConfig, frame_period_ms


@dataclass(frozen=True)
class Segment:
    """Sweeps [start, end) of one scene (an index into the sampler's scenes)."""

    scene: int
    start: int
    end: int


def split_segments(lengths: list[int], per_scene: int) -> list[Segment]:
    """Each scene of `lengths[i]` sweeps cut into `per_scene` near-equal contiguous parts
    (fewer where a scene is too short for parts of two sweeps)."""
    out = []
    for scene, n in enumerate(lengths):
        parts = max(1, min(per_scene, n // 2))
        bounds = np.linspace(0, n, parts + 1).round().astype(int)
        out += [Segment(scene, int(a), int(b)) for a, b in pairwise(bounds) if b > a]
    return out


@dataclass(frozen=True)
class StreamWindow:
    """One step's frames, time-major: frames[t][b], reset[t][b] (a segment's first frame)."""

    frames: list[list[Frame]]
    reset: list[list[bool]]

    def items(self, which: slice) -> StreamWindow:
        """The window of items `which` only (a data-parallel rank's share)."""
        return StreamWindow([row[which] for row in self.frames],
                            [row[which] for row in self.reset])

    @property
    def gaps(self) -> list[list[int]]:
        """Per item, the sweep gaps between its consecutive frames (0 where it reset)."""
        out = []
        for b in range(len(self.frames[0])):
            idx = [f.index for f in (row[b] for row in self.frames)]
            out.append([0 if self.reset[t + 1][b] else idx[t + 1] - idx[t]
                        for t in range(len(idx) - 1)])
        return out


class StreamSampler:
    """`batch_size` cursors streaming through scene segments of a dataset's split."""

    def __init__(self, ds: Dataset, intervals: IntervalConfig, batch_size: int,
                 segments_per_scene: int = 6) -> None:
        if batch_size < 1 or segments_per_scene < 1:
            raise ValueError("streaming needs batch_size >= 1 and segments_per_scene >= 1")
        self.ds = ds
        self.intervals = intervals
        self.frame_ms = intervals.frame_ms or frame_period_ms(ds)
        self.scenes = [s for s in ds.scenes if s.frames]
        if not self.scenes:
            raise ValueError(f"{ds.root}: the selected split has no frames")
        self.segments = split_segments([len(s.frames) for s in self.scenes], segments_per_scene)
        # per item: (segment index, sweep index of its last frame), None before its first
        self.cursors: list[tuple[int, int] | None] = [None] * batch_size

    def _advance(self, rng: np.random.Generator, cursor: tuple[int, int] | None
                 ) -> tuple[tuple[int, int], bool]:
        """The item's next frame (segment, sweep) and whether it starts a segment."""
        gap = int(self.intervals.draw_gaps(rng, 1, self.frame_ms)[0])
        if cursor is not None:
            seg, idx = cursor
            if idx + gap < self.segments[seg].end:
                return (seg, idx + gap), False
        seg = int(rng.integers(len(self.segments)))
        s = self.segments[seg]
        # a random phase within the first gap, so segments are not always cut the same way
        return (seg, s.start + int(rng.integers(0, min(gap, s.end - s.start)))), True

    def window(self, rng: np.random.Generator, length: int, shard: slice | None = None
               ) -> StreamWindow:
        """The next `length` frames of every item (cursors move on); with `shard`, the
        frames of those items only.

        Sharding by rank: every data-parallel rank moves all the cursors with the same
        draws (a few integers, no image) and keeps its own items, so the ranks walk
        distinct cursors, the cursors are the same on every rank (rank 0's checkpoint
        holds them all), and a run streams the same frames on any number of processes.
        """
        if length < 1:
            raise ValueError("a streaming window needs at least one frame")
        frames: list[list[Frame]] = []
        reset: list[list[bool]] = []
        for _ in range(length):
            row, flags = [], []
            for b, cursor in enumerate(self.cursors):
                nxt, starts = self._advance(rng, cursor)
                self.cursors[b] = nxt
                seg = self.segments[nxt[0]]
                row.append(self.scenes[seg.scene].frames[nxt[1]])
                flags.append(starts)
            frames.append(row)
            reset.append(flags)
        out = StreamWindow(frames, reset)
        return out if shard is None else out.items(shard)

    def state_dict(self) -> dict:
        """The cursors, JSON- and torch.save-able (the step's RNG is a function of the step)."""
        return {"cursors": [None if c is None else [int(c[0]), int(c[1])] for c in self.cursors],
                "segments": len(self.segments)}

    def load_state_dict(self, state: dict) -> None:
        cursors = state.get("cursors")
        if (not isinstance(cursors, list) or len(cursors) != len(self.cursors)
                or state.get("segments") != len(self.segments)):
            raise ValueError(
                f"stream state of {len(cursors) if isinstance(cursors, list) else '?'} cursors "
                f"over {state.get('segments')} segments does not fit this run "
                f"({len(self.cursors)} cursors, {len(self.segments)} segments): a different "
                "batch size, dataset or segments_per_scene")
        out = []
        for c in cursors:
            if c is not None:
                seg, idx = int(c[0]), int(c[1])
                if not (0 <= seg < len(self.segments)
                        and self.segments[seg].start <= idx < self.segments[seg].end):
                    raise ValueError(f"stream cursor {c} lies outside its segment")
                c = (seg, idx)
            out.append(c)
        self.cursors = out
