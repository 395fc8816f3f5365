"""The deadline rule of streaming scoring (docs/architecture.md#7-what-is-scored): which
answer counts for a query.

For method m and query time t_q the scorer uses m's answer for t_q if it had
arrived by w(t_q) + grace, else the latest earlier answer of m that had (stale,
as in streaming AP), else nothing. w(t_q) = W0 + (t_q - T0) / rate is the
replayer's schedule, carried by each tick (its `wall`; one epoch per scene);
arrival times are the scorer's receive times moved onto the replayer's clock by
the measured offset (the run's `clock_offset_us` meta).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from ..messages import Detections, Stream, Tick
from .records import RunData


@dataclass(frozen=True)
class Deadlines:
    """Each query's deadline is its tick's scheduled wall time w(t_q) on the replayer's
    clock (one epoch per scene); arrivals are moved onto that clock by the scorer's offset."""

    offset_us: int  # replayer clock minus scorer clock
    due: dict[tuple[str, int], int]  # (scene, t) -> scheduled wall time of that sweep

    def wall_of(self, scene: str, t: int) -> float:
        """w(t) of a sweep on the replayer's clock, NaN if no tick for it was logged."""
        w = self.due.get((scene, int(t)))
        return float("nan") if w is None else float(w)


def deadlines_of(run: RunData) -> Deadlines:
    """The run's schedule (from its ticks) and the scorer's measured offset (0 if none was)."""
    due = {(tick.scene, tick.t): tick.wall for _, tick in run.ticks}
    return Deadlines(int(run.meta.get("clock_offset_us", 0)), due)


def queries_of(run: RunData) -> list[Tick]:
    """The query times: one tick per (scene, t), in scene then time order."""
    return sorted({(t.scene, t.t): t for _, t in run.ticks}.values(), key=lambda q: (q.scene, q.t))


def select_outputs(
    queries: list[Tick], streams: list[tuple[int, Stream]], offset_us: int, grace_us: float
) -> list[tuple[Stream | None, bool]]:
    """For each query, the stream answer that had arrived by its deadline (and whether it is
    stale: an answer for an earlier query time); (None, False) if none had.

    `streams` are (scorer receive time, answer) of one method; `offset_us` moves the receive
    times onto the replayer's clock, where the deadline is the query's tick wall + grace.
    """
    pick = _latest_arrived(queries, [(recv, s.scene, s.t) for recv, s in streams],
                           offset_us, grace_us)
    return [(None, False) if k < 0 else (streams[k][1], streams[k][1].t != q.t)
            for q, k in zip(queries, pick, strict=True)]


def latest_detections(
    queries: list[Tick], detections: list[tuple[int, Detections]], offset_us: int,
    grace_us: float,
) -> list[Detections | None]:
    """For each query, the newest detection (data time t0 <= t_q) that had reached the
    scorer by the query's deadline, None if none had: what a compensator fed by these
    detections could have answered from (the oracle's input, by the same rule as streams)."""
    pick = _latest_arrived(queries, [(recv, d.scene, d.t0) for recv, d in detections],
                           offset_us, grace_us)
    return [None if k < 0 else detections[k][1] for k in pick]


def _latest_arrived(
    queries: list[Tick], items: list[tuple[int, str, int]], offset_us: int, grace_us: float
) -> list[int]:
    """Per query, the index into `items` ((receive time, scene, data time)) of the latest
    data time at or before t_q among those of its scene that had arrived by its deadline
    (the first such, as logged), -1 if none had."""
    by_scene: dict[str, list[int]] = defaultdict(list)
    for k, (_, scene, _) in enumerate(items):
        by_scene[scene].append(k)
    asked: dict[str, list[int]] = defaultdict(list)
    for i, q in enumerate(queries):
        asked[q.scene].append(i)
    out = [-1] * len(queries)
    for scene, rows in asked.items():
        ks = by_scene.get(scene)
        if not ks:
            continue
        t = np.array([items[k][2] for k in ks], np.int64)
        arrival = np.array([items[k][0] for k in ks], np.int64) + offset_us
        q_t = np.array([queries[i].t for i in rows], np.int64)
        deadline = np.array([queries[i].wall for i in rows], np.int64) + grace_us
        ok = (t <= q_t[:, None]) & (arrival <= deadline[:, None])  # queries x items
        best = np.argmax(np.where(ok, t, np.iinfo(np.int64).min), axis=1)
        for j, i in enumerate(rows):
            if ok[j, best[j]]:
                out[i] = ks[int(best[j])]
    return out


def own_answer_counts(
    queries: list[Tick], streams: list[tuple[int, Stream]], offset_us: int, grace_us: float
) -> tuple[int, int]:
    """(late, missing): queries whose own answer (same scene and query time) first arrived
    after the deadline, and queries that never got one.

    They tell a compensator that fell behind (late: a loaded host) from one that skipped
    ticks (missing), which `select_outputs` alone can't: both leave a query unanswered or
    stale.
    """
    first: dict[tuple[str, int], int] = {}
    for recv, s in streams:
        key = (s.scene, s.t)
        if key not in first or recv < first[key]:
            first[key] = recv
    arrival = np.array([first.get((q.scene, q.t), -1) for q in queries], np.int64)
    deadline = np.array([q.wall for q in queries], np.int64) + int(grace_us)
    have = arrival >= 0
    late = have & (arrival + offset_us > deadline)
    return int(late.sum()), int((~have).sum())
