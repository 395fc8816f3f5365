"""The query times of a run with what was scored at each: GT and every method's answer.

Each method's answer at a query is chosen by the scorer's own deadline rule
(`select_outputs` with the run's grace and clock offset) and the ground truth is the
scorer's (`GroundTruthCache`, the devkit's range and visibility filters), so a person
looks at exactly what the numbers were computed from.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from lasp.shared.boxes import Boxes
from lasp.shared.data.errors import DatasetError
from lasp.shared.data.frames import Frame
from lasp.shared.messages import Stream, Tick
from lasp.shared.metrics import in_range
from lasp.shared.metrics.filters import ego_distance
from lasp.shared.scoring.deadlines import select_outputs
from lasp.shared.scoring.ground_truth import GroundTruthCache

from .boxes3d import matched_count
from .errors import ViewError
from .source import RunSource


@dataclass(frozen=True)
class Answer:
    """One method's scored answer at one query time (boxes filtered by score for display)."""

    boxes: Boxes  # the answer's boxes with score >= the view's minimum
    stale: bool  # an answer for an earlier query time (the deadline was missed)
    answered: bool  # some answer had arrived by the deadline
    age_ms: float  # query time minus the data time of the detection it came from; NaN if none
    latency_ms: float  # the method's own answer for this time: arrival - w(t); NaN if never
    matched: int  # scored GT boxes with a shown box of the same class within 2 m


@dataclass(frozen=True)
class QueryState:
    """Everything shown at one query time."""

    tick: Tick
    scene_name: str
    frame: Frame  # the dataroot's frame (camera images, ego pose)
    gt: Boxes  # the ground truth the scorer counts (in range, seen by a camera)
    answers: dict[str, Answer]

    @property
    def ego_to_global(self) -> np.ndarray:
        return self.frame.ego_to_global


def query_states(
    src: RunSource, methods: list[str], scene: str | None = None, min_score: float = 0.3
) -> Iterator[QueryState]:
    """The states of every query of `scene` (every scene if None), in scored order."""
    queries = [q for q in src.queries if scene is None or q.scene == scene]
    chosen = {m: _chosen(src, m) for m in methods}
    latency = {m: _latency_ms(src, src.run.streams.get(m, [])) for m in methods}
    gt_cache = GroundTruthCache(src.ds)
    for q in queries:
        try:
            frame = src.ds.frame_at(q.scene, q.t)
        except DatasetError:
            raise ViewError(f"dataroot {src.ds.root} has no frame of scene {q.scene} at "
                            f"t={q.t}: is it the dataroot of this run? (pass --data DIR)") from None
        gt = _scored_gt(gt_cache, q)
        answers = {
            m: _answer(q, *chosen[m].get((q.scene, q.t), (None, False)), gt,
                       latency[m].get((q.scene, q.t), math.nan), min_score)
            for m in methods
        }
        yield QueryState(q, src.scene_name(q.scene), frame, gt, answers)


def count_queries(src: RunSource, scene: str | None) -> int:
    return sum(scene is None or q.scene == scene for q in src.queries)


def _chosen(src: RunSource, method: str) -> dict[tuple[str, int], tuple[Stream | None, bool]]:
    """(scene, t) -> the answer the deadline rule scored, and whether it was stale."""
    picks = select_outputs(src.queries, src.run.streams.get(method, []),
                           src.deadlines.offset_us, src.grace_ms * 1e3)
    return {(q.scene, q.t): p for q, p in zip(src.queries, picks, strict=True)}


def _latency_ms(src: RunSource, streams: list[tuple[int, Stream]]) -> dict[tuple[str, int], float]:
    """(scene, t) -> when the method's own answer for t arrived after w(t), in ms (the
    report's answer delay, per query)."""
    d = src.deadlines
    return {(s.scene, s.t): (recv + d.offset_us - d.wall_of(s.scene, s.t)) / 1e3
            for recv, s in streams}


def _scored_gt(cache: GroundTruthCache, q: Tick) -> Boxes:
    g = cache.get(q.scene, q.t)
    if g is None:
        return Boxes.empty()
    boxes, pts, ego_xy = g
    return boxes.select(in_range(boxes, ego_distance(boxes, ego_xy)) & (pts != 0))


def _answer(q: Tick, s: Stream | None, stale: bool, gt: Boxes, latency_ms: float,
            min_score: float) -> Answer:
    if s is None:
        return Answer(Boxes.empty(), False, False, math.nan, latency_ms, 0)
    shown = s.boxes.select(s.boxes.score >= min_score)
    age = (q.t - s.t0) / 1e3 if s.has_source else math.nan
    return Answer(shown, stale, True, age, latency_ms, matched_count(gt, shown))
