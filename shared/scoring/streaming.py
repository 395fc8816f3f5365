"""Scoring a run as streaming perception (DESIGN section 6) and offline, from its log.

For method m and query time t_q the scorer uses m's answer for t_q if it had
arrived by w(t_q) + grace, else the latest earlier answer of m that had (stale,
as in streaming AP), else nothing. w(t_q) = W0 + (t_q - T0) / rate is the
replayer's schedule, carried by each tick (its `wall`; one epoch per scene);
arrival times are the scorer's receive times moved onto the replayer's clock by
the measured offset. Offline scores the same detections at their own
frame times. Everything is recomputed from the log, so `lasp score --log` gives
the numbers the live scorer gave.
"""

from __future__ import annotations

import itertools
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from ..boxes import Boxes
from ..classes import DETECTION_CLASSES
from ..data.errors import DatasetError
from ..data.reader import Dataset
from ..messages import Control, Detections, MessageError, Stream, Tick, decode
from ..metrics import DetectionConfig, evaluate_detection, in_range
from ..metrics.trajectory import evaluate_trajectories
from .runlog import META_TOPIC, LogRecord, meta_of

DEFAULT_GRACE_MS = 50.0
AGE_BINS_MS = (0.0, 100.0, 200.0, 300.0, 500.0, np.inf)


@dataclass
class RunData:
    """The decoded log: what arrived, when (scorer clock, us)."""

    meta: dict
    ticks: list[tuple[int, Tick]] = field(default_factory=list)
    detections: list[tuple[int, Detections]] = field(default_factory=list)
    streams: dict[str, list[tuple[int, Stream]]] = field(default_factory=lambda: defaultdict(list))
    controls: list[tuple[int, Control]] = field(default_factory=list)
    malformed: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    duplicates: int = 0


def parse_records(records: list[LogRecord]) -> RunData:
    """Decode every logged payload; malformed ones are counted per topic, duplicates dropped."""
    run = RunData(meta=meta_of(records))
    seen: set[tuple] = set()
    for rec in records:
        if rec.topic == META_TOPIC:
            continue
        try:
            msg = decode(rec.payload)
        except MessageError:
            run.malformed[_topic_kind(rec.topic)] += 1
            continue
        key = _identity(msg)
        if key is not None:
            if key in seen:
                run.duplicates += 1
                continue
            seen.add(key)
        if isinstance(msg, Tick):
            run.ticks.append((rec.recv_wall, msg))
        elif isinstance(msg, Detections):
            run.detections.append((rec.recv_wall, msg))
        elif isinstance(msg, Stream):
            run.streams[msg.method].append((rec.recv_wall, msg))
        elif isinstance(msg, Control):
            run.controls.append((rec.recv_wall, msg))
    return run


def _topic_kind(topic: str) -> str:
    parts = topic.split("/")
    return parts[2] if len(parts) > 2 else topic


def _identity(msg: object) -> tuple | None:
    if isinstance(msg, Tick):
        return ("tick", msg.scene, msg.t)
    if isinstance(msg, Detections):
        return ("det", msg.worker, msg.seq)
    if isinstance(msg, Stream):
        return ("stream", msg.method, msg.scene, msg.t)
    return None


class GroundTruthCache:
    """GT per (scene, t), with the devkit's filters' inputs (ego position, point counts)."""

    def __init__(self, ds: Dataset) -> None:
        self.ds = ds
        self._cache: dict[tuple[str, int], tuple[Boxes, np.ndarray, np.ndarray] | None] = {}
        self.missing = 0

    def get(self, scene: str, t: int) -> tuple[Boxes, np.ndarray, np.ndarray] | None:
        key = (scene, int(t))
        if key not in self._cache:
            try:
                frame = self.ds.frame_at(scene, t)
            except DatasetError:
                self.missing += 1
                self._cache[key] = None
                return None
            gt = self.ds.ground_truth(frame)
            self._cache[key] = (gt.boxes, gt.num_pts, frame.ego_to_global[:2, 3].copy())
        return self._cache[key]

    def with_future(self, scene: str, t: int, times: np.ndarray) -> Boxes | None:
        """GT boxes at t whose traj holds their future at `times` (NaN where unknown)."""
        try:
            frame = self.ds.frame_at(scene, t)
        except DatasetError:
            return None
        gt = self.ds.ground_truth(frame)
        xy, valid = self.ds.tracks.future(gt.instance, np.full(len(gt.instance), t), times)
        xy = np.where(valid[..., None], xy, np.nan)
        n = len(gt.boxes)
        b = gt.boxes
        return Boxes(
            b.center,
            b.size,
            b.yaw,
            b.velocity,
            b.label,
            b.score,
            b.attribute,
            traj=xy.reshape(n, 1, len(times), 2),
            traj_prob=np.ones((n, 1)),
            traj_times=np.asarray(times, np.float64),
        )


@dataclass(frozen=True)
class Clock:
    """Each query's deadline is its tick's scheduled wall time w(t_q) on the replayer's
    clock (one epoch per scene); arrivals are moved onto that clock by the scorer's offset."""

    offset_us: int  # replayer clock minus scorer clock
    due: dict[tuple[str, int], int]  # (scene, t) -> scheduled wall time of that sweep

    def wall_of(self, scene: str, t: int) -> float:
        w = self.due.get((scene, int(t)))
        return float("nan") if w is None else float(w)


def run_clock(run: RunData) -> Clock:
    due = {(tick.scene, tick.t): tick.wall for _, tick in run.ticks}
    return Clock(int(run.meta.get("clock_offset_us", 0)), due)


def select_outputs(
    queries: list[Tick], streams: list[tuple[int, Stream]], offset_us: int, grace_us: float
) -> list[tuple[Stream | None, bool]]:
    """For each query, the stream answer that had arrived by its deadline (and whether it is
    stale: an answer for an earlier query time)."""
    by_scene: dict[str, list[tuple[int, Stream]]] = defaultdict(list)
    for recv, s in streams:
        by_scene[s.scene].append((recv, s))
    arrays = {}
    for scene, items in by_scene.items():
        t = np.array([s.t for _, s in items], np.int64)
        arrival = np.array([recv for recv, _ in items], np.int64) + offset_us
        arrays[scene] = (t, arrival, [s for _, s in items])
    out: list[tuple[Stream | None, bool]] = []
    for q in queries:
        if q.scene not in arrays:
            out.append((None, False))
            continue
        t, arrival, items = arrays[q.scene]
        deadline = q.wall + grace_us
        ok = (t <= q.t) & (arrival <= deadline)
        if not ok.any():
            out.append((None, False))
            continue
        k = int(np.flatnonzero(ok)[np.argmax(t[ok])])
        out.append((items[k], int(t[k]) != q.t))
    return out


def scored_classes(gt_cache: GroundTruthCache, keys: list[tuple[str, int]]) -> tuple[str, ...]:
    """Classes with ground truth (in range, seen) at any query: what mAP and NDS average over.

    The devkit averages over all ten classes, scoring a class without ground truth as AP 0;
    a short synthetic run need not contain every class, so such classes are left out
    (and listed in the report) rather than counted as failures.
    """
    present: set[int] = set()
    for key in keys:
        g = gt_cache.get(*key)
        if g is None or not len(g[0]):
            continue
        boxes, pts, ego = g
        ok = in_range(boxes, np.linalg.norm(boxes.center[:, :2] - ego, axis=1)) & (pts != 0)
        present.update(np.unique(boxes.label[ok]).tolist())
    return tuple(c for i, c in enumerate(DETECTION_CLASSES) if i in present)


def _metrics(
    gt_cache: GroundTruthCache,
    keys: list[tuple[str, int]],
    preds: list[Boxes],
    config: DetectionConfig | None = None,
) -> dict:
    gts, pts, ego, keep_pred = [], [], [], []
    for key, pred in zip(keys, preds, strict=True):
        g = gt_cache.get(*key)
        if g is None:
            continue
        gts.append(g[0])
        pts.append(g[1])
        ego.append(g[2])
        keep_pred.append(pred)
    if not gts:
        return {"samples": 0}
    m = evaluate_detection(
        gts, keep_pred, config, ego_xy=np.asarray(ego), gt_num_pts=pts, on_excess="truncate"
    )
    d = m.to_dict()
    return {
        k: d[k] for k in ("mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE", "per_class_AP")
    } | {"samples": len(gts)}


def _pct(x: np.ndarray, q: float) -> float | None:
    return float(np.percentile(x, q)) if len(x) else None


def _stats_ms(x_us: np.ndarray) -> dict:
    x = np.asarray(x_us, np.float64) / 1e3
    return {
        "count": len(x),
        "mean": float(x.mean()) if len(x) else None,
        "p50": _pct(x, 50),
        "p95": _pct(x, 95),
        "p99": _pct(x, 99),
        "max": float(x.max()) if len(x) else None,
    }


def _described_detectors(run: RunData) -> str | None:
    """What the workers said they run (Detections.info `description`, else the plugin name)."""
    seen = sorted({str(d.info.get("description") or d.detector) for _, d in run.detections})
    return "; ".join(seen) if seen else None


def score_run(
    run: RunData, ds: Dataset, grace_ms: float = DEFAULT_GRACE_MS, with_age_bins: bool = True
) -> dict:
    """The whole evaluation of a run: per-method online and offline metrics, latency stats."""
    clock = run_clock(run)
    queries = sorted(
        {(t.scene, t.t): t for _, t in run.ticks}.values(), key=lambda q: (q.scene, q.t)
    )
    gt_cache = GroundTruthCache(ds)
    report: dict = {
        "run": run.meta.get("run"),
        "grace_ms": grace_ms,
        "queries": len(queries),
        "detector": run.meta.get("detector_label") or _described_detectors(run),
        "malformed": dict(run.malformed),
        "duplicates": run.duplicates,
        "methods": {},
        "workers": {},
    }
    if not queries:
        report["error"] = "the log holds no ticks: nothing was played or nothing reached the scorer"
        return report
    report["scorer_clock_offset_us"] = clock.offset_us
    keys = [(q.scene, q.t) for q in queries]
    classes = scored_classes(gt_cache, keys)
    report["classes"] = list(classes)
    if not classes:
        report["error"] = "no ground truth at any query time"
        return report
    config = DetectionConfig(class_names=classes)
    offline = _offline(run, gt_cache, config)
    report["played_s"] = _played_s(queries)
    report["workers"] = _worker_stats(run, clock, len(queries), report["played_s"])
    report["replayer"] = _replayer_counts(run)
    for method, streams in sorted(run.streams.items()):
        chosen = select_outputs(queries, streams, clock.offset_us, grace_ms * 1e3)
        preds = [s.boxes if s is not None else Boxes.empty() for s, _ in chosen]
        online = _metrics(gt_cache, keys, preds, config)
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
            "offline": off.get("metrics", {}),
            "online_offline_ratio": _ratio(online.get("mAP"), off.get("metrics", {}).get("mAP")),
            "answered": int(sum(s is not None for s, _ in chosen)),
            "stale": int(sum(stale for s, stale in chosen if s is not None)),
            "unanswered": int(sum(s is None for s, _ in chosen)),
            "detection_age_ms": _stats_ms(age),
            "answer_delay_ms": _stats_ms(
                np.array(
                    [recv + clock.offset_us - clock.wall_of(s.scene, s.t) for recv, s in streams]
                )
            ),
        }
        if with_age_bins:
            entry["mAP_by_age_ms"] = _by_age(gt_cache, queries, chosen, config)
        report["methods"][method] = entry
    report["offline"] = {w: o["metrics"] for w, o in offline.items()}
    report["trajectory"] = _trajectories(run, gt_cache)
    report["ground_truth_missing"] = gt_cache.missing
    return report


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b <= 0 else float(a / b)


def _offline(run: RunData, gt_cache: GroundTruthCache, config: DetectionConfig) -> dict[str, dict]:
    by_worker: dict[str, list[Detections]] = defaultdict(list)
    for _, d in run.detections:
        by_worker[d.worker].append(d)
    out = {}
    for worker, dets in by_worker.items():
        keys = [(d.scene, d.t0) for d in dets]
        out[worker] = {"metrics": _metrics(gt_cache, keys, [d.boxes for d in dets], config)}
    return out


def _by_age(
    gt_cache: GroundTruthCache,
    queries: list[Tick],
    chosen: list[tuple[Stream | None, bool]],
    config: DetectionConfig,
) -> list[dict]:
    age = np.array(
        [
            (q.t - s.t0) / 1e3 if s is not None and s.has_source else np.nan
            for q, (s, _) in zip(queries, chosen, strict=True)
        ]
    )
    rows = []
    for lo, hi in itertools.pairwise(AGE_BINS_MS):
        sel = np.flatnonzero((age >= lo) & (age < hi))
        if len(sel) < 3:
            continue
        m = _metrics(
            gt_cache,
            [(queries[i].scene, queries[i].t) for i in sel],
            [chosen[i][0].boxes for i in sel],
            config,
        )
        rows.append(
            {
                "age_ms": [lo, None if np.isinf(hi) else hi],
                "queries": len(sel),
                "mAP": m.get("mAP"),
                "mATE": m.get("mATE"),
            }
        )
    return rows


def _played_s(queries: list[Tick]) -> float:
    """Seconds of wall time the replayer played: per scene, first to last tick plus one
    frame interval (what the worker had to keep up with)."""
    total = 0.0
    by_scene: dict[str, list[int]] = defaultdict(list)
    for q in queries:
        by_scene[q.scene].append(q.wall)
    for walls in by_scene.values():
        w = np.sort(np.asarray(walls, np.int64))
        step = float(np.median(np.diff(w))) if len(w) > 1 else 0.0
        total += (float(w[-1] - w[0]) + step) / 1e6
    return total


def _worker_stats(run: RunData, clock: Clock, n_queries: int, played_s: float = 0.0) -> dict:
    out = {}
    by_worker: dict[str, list[tuple[int, Detections]]] = defaultdict(list)
    for recv, d in run.detections:
        by_worker[d.worker].append((recv, d))
    published = _published_frames(run) or n_queries
    for worker, items in by_worker.items():
        d = [x for _, x in items]
        recv = np.array([r for r, _ in items], np.int64)
        off_w = np.array([int(x.info.get("clock_offset_us", 0)) for x in d], np.int64)
        w_end = np.array([x.w_end for x in d], np.int64) + off_w
        out[worker] = {
            "detector": d[0].detector,
            "frames_processed": len(d),
            # streaming frame rate: frames the worker answered per second of play
            "fps": len(d) / played_s if played_s > 0 else None,
            "frames_published": published,
            "drop_rate": float(1 - len(d) / published) if published else None,
            "processing_ms": _stats_ms(np.array([x.w_end - x.w_start for x in d])),
            "worker_latency_ms": _stats_ms(np.array([x.w_end - x.w_recv for x in d])),
            "frame_transport_ms": _stats_ms(
                np.array([x.w_recv for x in d]) + off_w - np.array([x.w_frame for x in d])
            ),
            "detection_transport_ms": _stats_ms(recv + clock.offset_us - w_end),
            "end_to_end_ms": _stats_ms(
                recv + clock.offset_us - np.array([clock.wall_of(x.scene, x.t0) for x in d])
            ),
            "cpu_share": _last_info(d, "cpu_share"),
            "threads": _last_info(d, "threads"),  # the worker's compute threads
            "throttle": _last_info(d, "throttle"),
            "clock_offset_us": _last_info(d, "clock_offset_us"),  # the worker's, to the replayer
        }
    return out


def _last_info(d: list[Detections], key: str):
    for x in reversed(d):
        if key in x.info:
            return x.info[key]
    return None


def _replayer_counts(run: RunData) -> dict | None:
    """The replayer's own end-of-stream figures (frames, jitter, achieved period)."""
    for _, c in run.controls:
        if c.op == "end_of_stream" and c.sender == "replayer":
            return dict(c.counts)
    return None


def _published_frames(run: RunData) -> int:
    return int((_replayer_counts(run) or {}).get("frames", 0))


def _trajectories(run: RunData, gt_cache: GroundTruthCache) -> dict | None:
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
