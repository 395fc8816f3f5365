"""Scoring a run from its log: per method online (the deadline rule), per worker offline.

Online applies the deadline rule (deadlines.py) at every query time; offline scores
the same detections at their own frame times, without latency; the headline figure
is their ratio (docs/architecture.md#7-what-is-scored). Everything is recomputed from the log, so
`lasp score --log` gives the numbers the live scorer gave.

Beside the real methods, the analysis-only oracle (shared/compensation/oracle.py):
each worker's detections, chosen by the same deadline rule, moved by the true motion
of the ground truth they match. Ground truth never travels on the bus, so it can only
be built here; its entry says `analysis_only` and is no compensator of the run.
Every method's online answers are also broken down by GT speed (`by_speed`).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from ..boxes import Boxes
from ..compensation.oracle import LABEL as ORACLE_LABEL
from ..compensation.oracle import NAME as ORACLE
from ..compensation.oracle import oracle_move
from ..contract import compensator_name
from ..data.reader import Dataset
from ..messages import Detections, Stream, Tick
from ..metrics import DetectionConfig, in_range
from ..metrics.breakdown import displacement_by_speed
from ..metrics.filters import ego_distance
from ..metrics.trajectory import evaluate_trajectories
from ..settings import GRACE_MS
from .deadlines import (
    Deadlines,
    deadlines_of,
    latest_detections,
    own_answer_counts,
    queries_of,
    select_outputs,
)
from .detection import detection_metrics
from .ground_truth import GroundTruthCache, scored_classes
from .latency import answer_ages_us, by_age, playback_rate, played_s, stats_ms, worker_stats
from .outages import Outage, find_outages
from .outcome import run_outcome
from .records import RunData, described_detectors, finished_senders, replayer_counts
from .run_report import RunReport


def score_run(
    run: RunData, ds: Dataset, grace_ms: float = GRACE_MS, with_age_bins: bool = True,
    with_analysis: bool = True,
) -> RunReport:
    """The whole evaluation of a run: per-method online and offline metrics, latency stats.

    `with_analysis` adds the oracle entries and every method's `by_speed` (the live
    gauges, which show neither, leave them out to stay cheap).
    """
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
    rate, rate_by_scene = playback_rate(queries, _worker_rate(run))
    workers = worker_stats(run, deadlines, len(queries), played, rate)
    replayer = replayer_counts(run)
    methods = {
        method: _method_entry(
            run.streams.get(method, []), queries, deadlines, grace_ms, gt_cache, config,
            offline, with_age_bins, with_analysis,
        )
        for method in sorted(set(run.streams) | _compensators_seen(run))
    }
    outages = find_outages(run)
    origin = min(r for r, _ in run.ticks)
    _mark_gone_compensators(methods, outages, run, origin)
    compensators = list(methods)  # the oracle is none: no process, no end of stream
    if with_analysis:
        methods |= _oracle_entries(run, queries, deadlines, grace_ms, gt_cache, config,
                                   offline, with_age_bins)
    return RunReport(
        **head,
        outages=[o.to_dict(origin) for o in outages],
        outcome=run_outcome(run, outages, None, compensators),
        methods=methods,
        workers=workers,
        played_s=played,
        rate=rate,
        rate_by_scene=rate_by_scene if len(set(rate_by_scene.values())) > 1 else None,
        replayer=replayer,
        offline=offline,
        trajectory=_trajectories(run, gt_cache),
        ground_truth_missing=gt_cache.missing,
        clock=_sim_clock(run, replayer),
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
    with_analysis: bool = True,
) -> dict:
    """One method's report entry: its online score, and the offline score of its worker if it
    drew on exactly one."""
    keys = [(q.scene, q.t) for q in queries]
    chosen = select_outputs(queries, streams, deadlines.offset_us, grace_ms * 1e3)
    late, missing = own_answer_counts(queries, streams, deadlines.offset_us, grace_ms * 1e3)
    preds = [s.boxes if s is not None else Boxes.empty() for s, _ in chosen]
    online = detection_metrics(gt_cache, keys, preds, config)
    ages = answer_ages_us(queries, chosen)
    age = ages[np.isfinite(ages)].astype(np.int64)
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
        entry["mAP_by_age_ms"] = by_age(gt_cache, queries, ages, preds, config)
    if with_analysis:
        entry["by_speed"] = speed_breakdown(gt_cache, keys, preds)
    return entry


def _oracle_entries(
    run: RunData,
    queries: list[Tick],
    deadlines: Deadlines,
    grace_ms: float,
    gt_cache: GroundTruthCache,
    config: DetectionConfig,
    offline: dict[str, dict],
    with_age_bins: bool,
) -> dict[str, dict]:
    """The oracle's entry per worker ("oracle", or "oracle/<worker>" when there are several):
    at each query the worker's latest detection that had arrived by the deadline, moved by
    the true motion of the GT it matches from its data time to the query time."""
    by_worker: dict[str, list[tuple[int, Detections]]] = defaultdict(list)
    for recv, d in run.detections:
        by_worker[d.worker].append((recv, d))
    out = {}
    for worker in sorted(by_worker):
        name = ORACLE if len(by_worker) == 1 else f"{ORACLE}/{worker}"
        label = ORACLE_LABEL if len(by_worker) == 1 else ORACLE_LABEL.replace(ORACLE, name, 1)
        out[name] = _oracle_entry(by_worker[worker], queries, deadlines, grace_ms, gt_cache,
                                  config, offline.get(worker, {}), with_age_bins)
        out[name] = {"label": label, "analysis_only": True, "worker": worker} | out[name]
    return out


def _oracle_entry(
    detections: list[tuple[int, Detections]],
    queries: list[Tick],
    deadlines: Deadlines,
    grace_ms: float,
    gt_cache: GroundTruthCache,
    config: DetectionConfig,
    off: dict,
    with_age_bins: bool,
) -> dict:
    """One worker's oracle: its online score and the same fields as a compensator's entry.

    It answers every query by construction (nothing where no detection had arrived yet,
    as a compensator does), is never stale, late or missing: those fields are 0 so a
    reader of every entry sees no failed process in it."""
    keys = [(q.scene, q.t) for q in queries]
    chosen = latest_detections(queries, detections, deadlines.offset_us, grace_ms * 1e3)
    preds: list[Boxes] = []
    ages = np.full(len(queries), np.nan)
    boxes = matched = moved = 0
    for i, (q, d) in enumerate(zip(queries, chosen, strict=True)):
        if d is None:
            preds.append(Boxes.empty())
            continue
        ages[i] = q.t - d.t0
        boxes += len(d.boxes)
        src, dst = gt_cache.tracked(d.scene, d.t0), gt_cache.tracked(q.scene, q.t)
        if src is None or dst is None:  # no truth to follow: the boxes stay
            preds.append(oracle_move(d.boxes, _no_truth(), _no_truth()).boxes)
            continue
        m = oracle_move(d.boxes, src, dst)
        preds.append(m.boxes)
        matched += m.matched
        moved += m.moved
    online = detection_metrics(gt_cache, keys, preds, config)
    entry = {
        "online": online,
        "offline": off,
        "online_offline_ratio": _ratio(online.get("mAP"), off.get("mAP")),
        "answered": len(queries),
        "without_detection": int(sum(d is None for d in chosen)),
        "stale": 0,
        "unanswered": 0,
        "late": 0,
        "missing": 0,
        "detection_age_ms": stats_ms(ages[np.isfinite(ages)]),
        "boxes": boxes,  # detected boxes over the queries that had a detection
        "boxes_matched": matched,  # of those, matched to a GT object at their data time
        "boxes_moved": moved,  # of those, whose object still existed at the query time
    }
    if with_age_bins:
        entry["mAP_by_age_ms"] = by_age(gt_cache, queries, ages, preds, config)
    entry["by_speed"] = speed_breakdown(gt_cache, keys, preds)
    return entry


def _no_truth() -> tuple[Boxes, np.ndarray]:
    return Boxes.empty(), np.zeros(0, np.int64)


def speed_breakdown(
    gt_cache: GroundTruthCache, keys: list[tuple[str, int]], preds: list[Boxes]
) -> dict:
    """Matched displacement error of online answers per GT-speed bin, against the GT the
    devkit scores (in class range of the ego, hit by a point); predictions kept in range."""
    gts, kept = [], []
    for key, pred in zip(keys, preds, strict=True):
        g = gt_cache.get(*key)
        if g is None:
            continue
        boxes, pts, ego = g
        gts.append(boxes.select(in_range(boxes, ego_distance(boxes, ego)) & (pts != 0)))
        kept.append(pred.select(in_range(pred, ego_distance(pred, ego))))
    return displacement_by_speed(gts, kept)


def _sim_clock(run: RunData, replayer: dict | None) -> dict | None:
    """How a run on the simulated clock was timed (None for a wall-clock run): the
    workers' latency source, factor and seed (Detections.info), the barrier's rounds."""
    sims = {(str(d.info.get("sim_latency")), float(d.info.get("sim_factor", 1.0)),
             int(d.info.get("seed", 0)))
            for _, d in run.detections if d.info.get("clock") == "sim"}
    if not sims and "sim_rounds" not in (replayer or {}):
        return None
    out: dict = {"mode": "sim"}
    if len(sims) == 1:
        latency, factor, seed = sims.pop()
        out |= {"latency": latency, "seed": seed}
        if latency == "measured":
            out["factor"] = factor
    for key in ("sim_rounds", "sim_members", "sim_dropped"):
        if key in (replayer or {}):
            out[key.removeprefix("sim_")] = int(replayer[key])
    return out


def _worker_rate(run: RunData) -> float:
    """The playback rate the workers say they were dilated by (1 if none says)."""
    rates = {float(d.info["rate"]) for _, d in run.detections if "rate" in d.info}
    return rates.pop() if len(rates) == 1 else 1.0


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
