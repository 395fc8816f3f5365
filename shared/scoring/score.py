"""Scoring a run from its log: per method online (the deadline rule), per worker offline.

Online applies the deadline rule (deadlines.py) at every query time; offline scores
the same detections at their own frame times, without latency; the headline figure
is their ratio (DESIGN section 6). Everything is recomputed from the log, so
`lasp score --log` gives the numbers the live scorer gave.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from ..boxes import Boxes
from ..contract import compensator_name
from ..data.reader import Dataset
from ..messages import Detections, Stream, Tick
from ..metrics import DetectionConfig
from ..metrics.trajectory import evaluate_trajectories
from ..settings import GRACE_MS
from .deadlines import Deadlines, deadlines_of, own_answer_counts, queries_of, select_outputs
from .detection import detection_metrics
from .ground_truth import GroundTruthCache, scored_classes
from .latency import by_age, played_s, stats_ms, worker_stats
from .outages import Outage, find_outages
from .outcome import run_outcome
from .records import RunData, described_detectors, finished_senders, replayer_counts
from .run_report import RunReport


def score_run(
    run: RunData, ds: Dataset, grace_ms: float = GRACE_MS, with_age_bins: bool = True
) -> RunReport:
    """The whole evaluation of a run: per-method online and offline metrics, latency stats."""
    deadlines = deadlines_of(run)
    queries = queries_of(run)
    gt_cache = GroundTruthCache(ds)
    head = {
        "run": run.meta.get("run"),
        "grace_ms": grace_ms,
        "queries": len(queries),
        "detector": run.meta.get("detector_label") or described_detectors(run),
        "malformed": dict(run.malformed),
        "duplicates": run.duplicates,
    }
    if not queries:
        error = "the log holds no ticks: nothing was played or nothing reached the scorer"
        return RunReport(**head, error=error, outcome=run_outcome(run, [], error, []))
    keys = [(q.scene, q.t) for q in queries]
    classes = scored_classes(gt_cache, keys)
    head |= {"scorer_clock_offset_us": deadlines.offset_us, "classes": list(classes)}
    if not classes:
        error = "no ground truth at any query time"
        return RunReport(**head, error=error, outcome=run_outcome(run, [], error, []))
    config = DetectionConfig(class_names=classes)
    offline = _offline(run, gt_cache, config)
    played = played_s(queries)
    workers = worker_stats(run, deadlines, len(queries), played)
    replayer = replayer_counts(run)
    methods = {
        method: _method_entry(
            run.streams.get(method, []), queries, deadlines, grace_ms, gt_cache, config,
            offline, with_age_bins,
        )
        for method in sorted(set(run.streams) | _compensators_seen(run))
    }
    outages = find_outages(run)
    origin = min(r for r, _ in run.ticks)
    _mark_gone_compensators(methods, outages, run, origin)
    return RunReport(
        **head,
        outages=[o.to_dict(origin) for o in outages],
        outcome=run_outcome(run, outages, None, list(methods)),
        methods=methods,
        workers=workers,
        played_s=played,
        replayer=replayer,
        offline=offline,
        trajectory=_trajectories(run, gt_cache),
        ground_truth_missing=gt_cache.missing,
    )


def _method_entry(
    streams: list[tuple[int, Stream]],
    queries: list[Tick],
    deadlines: Deadlines,
    grace_ms: float,
    gt_cache: GroundTruthCache,
    config: DetectionConfig,
    offline: dict[str, dict],
    with_age_bins: bool,
) -> dict:
    """One method's report entry: its online score, and the offline score of its worker if it
    drew on exactly one."""
    keys = [(q.scene, q.t) for q in queries]
    chosen = select_outputs(queries, streams, deadlines.offset_us, grace_ms * 1e3)
    late, missing = own_answer_counts(queries, streams, deadlines.offset_us, grace_ms * 1e3)
    preds = [s.boxes if s is not None else Boxes.empty() for s, _ in chosen]
    online = detection_metrics(gt_cache, keys, preds, config)
    age = np.array(
        [
            q.t - s.t0
            for q, (s, _) in zip(queries, chosen, strict=True)
            if s is not None and s.has_source
        ],
        np.int64,
    )
    workers = {s.worker for s, _ in chosen if s is not None and s.worker}
    off = offline.get(next(iter(workers)), {}) if len(workers) == 1 else {}
    entry = {
        "online": online,
        "offline": off,
        "online_offline_ratio": _ratio(online.get("mAP"), off.get("mAP")),
        "answered": int(sum(s is not None for s, _ in chosen)),
        "stale": int(sum(stale for s, stale in chosen if s is not None)),
        "unanswered": int(sum(s is None for s, _ in chosen)),
        "late": late,
        "missing": missing,
        "detection_age_ms": stats_ms(age),
        "answer_delay_ms": stats_ms(
            np.array(
                [
                    recv + deadlines.offset_us - deadlines.wall_of(s.scene, s.t)
                    for recv, s in streams
                ]
            )
        ),
    }
    if with_age_bins:
        entry["mAP_by_age_ms"] = by_age(gt_cache, queries, chosen, config)
    return entry


def _compensators_seen(run: RunData) -> set[str]:
    """Methods whose compensator held a liveliness token during the run: scored even if
    none of their answers arrived (then every query is unanswered)."""
    prefix = compensator_name("")
    return {s[len(prefix):] for _, s, up in run.alive if up and s.startswith(prefix)}


def _mark_gone_compensators(methods: dict[str, dict], outages: list[Outage], run: RunData,
                            origin: int) -> None:
    """A method whose compensator was gone or never finished says so in its entry (`marked`),
    so its row is not read as if it had run."""
    finished = finished_senders(run)
    for method, entry in methods.items():
        name = compensator_name(method)
        gone = [o for o in outages if o.service == name]
        notes = [f"gone at {(o.start_us - origin) / 1e6:.1f} s"
                 + (", never back" if o.end_us is None else
                    f" for {(o.end_us - o.start_us) / 1e6:.1f} s") for o in gone]
        if name not in finished:
            notes.append("no end of stream")
        if notes:
            entry["marked"] = "; ".join(notes)


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b <= 0 else float(a / b)


def _offline(run: RunData, gt_cache: GroundTruthCache, config: DetectionConfig) -> dict[str, dict]:
    """Each worker's detections scored at their own frame times (no latency)."""
    by_worker: dict[str, list[Detections]] = defaultdict(list)
    for _, d in run.detections:
        by_worker[d.worker].append(d)
    return {
        worker: detection_metrics(gt_cache, [(d.scene, d.t0) for d in dets],
                                  [d.boxes for d in dets], config)
        for worker, dets in by_worker.items()
    }


def _trajectories(run: RunData, gt_cache: GroundTruthCache) -> dict | None:
    """minADE/minFDE/miss rate of the detections' predicted trajectories, if any had one."""
    dets = [d for _, d in run.detections if d.boxes.traj is not None and len(d.boxes)]
    if not dets:
        return None
    gts, preds = [], []
    for d in dets:
        g = gt_cache.with_future(d.scene, d.t0, d.boxes.traj_times)
        if g is not None:
            gts.append(g)
            preds.append(d.boxes)
    if not gts:
        return None
    return evaluate_trajectories(gts, preds).to_dict()
