"""Latency figures of a run: per-worker delays and rates, and the score by detection age.

Every delay is the difference of two wall times on one clock: the replayer's.
The scorer's receive times are moved there by its offset (`Deadlines.offset_us`),
a worker's by the offset it measured and sent in its `info`.

Time dilation: the replayer may play at a rate r != 1 (data time advances r µs per µs
of wall time), and a worker then pads in wall time so that its latency in data time
follows its profile. A wall delay d is then d x r of data time, which is what the
detections' age and the scores see; the worker figures give both (`*_data_ms`).
"""

from __future__ import annotations

import itertools
from collections import defaultdict

import numpy as np

from ..boxes import Boxes
from ..messages import Detections, Stream, Tick
from ..metrics import DetectionConfig
from .deadlines import Deadlines
from .detection import detection_metrics
from .ground_truth import GroundTruthCache
from .records import RunData, replayer_counts

AGE_BINS = 4  # quantile bins of the ages that occur (fixed bins put a slow detector in one)
AGE_BIN_ROUND_MS = 10.0


def _pct(x: np.ndarray, q: float) -> float | None:
    return float(np.percentile(x, q)) if len(x) else None


def stats_ms(x_us: np.ndarray) -> dict:
    """Count, mean, p50/p95/p99 and max in ms of µs samples (None where there are none)."""
    x = np.asarray(x_us, np.float64) / 1e3
    return {
        "count": len(x),
        "mean": float(x.mean()) if len(x) else None,
        "p50": _pct(x, 50),
        "p95": _pct(x, 95),
        "p99": _pct(x, 99),
        "max": float(x.max()) if len(x) else None,
    }


def played_s(queries: list[Tick]) -> float:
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


def playback_rate(queries: list[Tick], fallback: float = 1.0) -> tuple[float, dict[str, float]]:
    """(rate, per scene): data time per wall time over each scene's ticks (first to last;
    one epoch per scene), the median over scenes; `fallback` where no scene has two ticks.

    Tick walls are whole µs, so each estimate is rounded to 4 significant digits (a 1 µs
    rounding over the shortest span of two sweeps is below that).
    """
    spans: dict[str, list[tuple[int, int]]] = defaultdict(list)
    for q in queries:
        spans[q.scene].append((q.t, q.wall))
    by_scene = {}
    for scene, tw in spans.items():
        a = np.asarray(tw, np.int64)
        dt, dw = int(a[:, 0].max() - a[:, 0].min()), int(a[:, 1].max() - a[:, 1].min())
        if dt > 0 and dw > 0:
            by_scene[scene] = float(f"{dt / dw:.4g}")
    rate = float(f"{np.median(list(by_scene.values())):.4g}") if by_scene else float(fallback)
    return rate, by_scene


def worker_stats(
    run: RunData, deadlines: Deadlines, n_queries: int, played: float = 0.0, rate: float = 1.0
) -> dict[str, dict]:
    """Per worker: frames taken and dropped, streaming rate, and each stage's delay, in wall
    time and (`*_data_ms`, `fps_data`) in data time at the playback `rate`."""
    out = {}
    by_worker: dict[str, list[tuple[int, Detections]]] = defaultdict(list)
    for recv, d in run.detections:
        by_worker[d.worker].append((recv, d))
    published = int((replayer_counts(run) or {}).get("frames", 0)) or n_queries
    for worker, items in by_worker.items():
        d = [x for _, x in items]
        recv = np.array([r for r, _ in items], np.int64)
        off_w = np.array([int(x.info.get("clock_offset_us", 0)) for x in d], np.int64)
        w_end = np.array([x.w_end for x in d], np.int64) + off_w
        processing = np.array([x.w_end - x.w_start for x in d], np.float64)
        latency = np.array([x.w_end - x.w_recv for x in d], np.float64)
        end_to_end = recv + deadlines.offset_us - np.array(
            [deadlines.wall_of(x.scene, x.t0) for x in d]
        )
        fps = len(d) / played if played > 0 else None
        out[worker] = {
            "detector": d[0].detector,
            "frames_processed": len(d),
            # streaming frame rate: frames the worker answered per second of play
            "fps": fps,
            "fps_data": fps / rate if fps is not None else None,  # per second of data time
            "frames_published": published,
            "drop_rate": float(1 - len(d) / published) if published else None,
            "processing_ms": stats_ms(processing),
            "processing_data_ms": stats_ms(processing * rate),
            "worker_latency_ms": stats_ms(latency),
            "worker_latency_data_ms": stats_ms(latency * rate),
            "frame_transport_ms": stats_ms(
                np.array([x.w_recv for x in d]) + off_w - np.array([x.w_frame for x in d])
            ),
            "detection_transport_ms": stats_ms(recv + deadlines.offset_us - w_end),
            "end_to_end_ms": stats_ms(end_to_end),
            "end_to_end_data_ms": stats_ms(end_to_end * rate),
            "cpu_share": _last_info(d, "cpu_share"),
            "threads": _last_info(d, "threads"),  # the worker's compute threads
            "throttle": _last_info(d, "throttle"),
            "clock_offset_us": _last_info(d, "clock_offset_us"),  # the worker's, to the replayer
        }
    return out


def _last_info(d: list[Detections], key: str) -> object:
    for x in reversed(d):
        if key in x.info:
            return x.info[key]
    return None


def answer_ages_us(
    queries: list[Tick], chosen: list[tuple[Stream | None, bool]]
) -> np.ndarray:
    """Per query, the data-time age (t_q - t0, µs) of the detection its answer came from,
    NaN where the answer came from none."""
    return np.array(
        [
            float(q.t - s.t0) if s is not None and s.has_source else np.nan
            for q, (s, _) in zip(queries, chosen, strict=True)
        ],
        np.float64,
    )


def age_bins_ms(age_ms: np.ndarray, bins: int = AGE_BINS) -> list[float]:
    """Bin edges (ms) over the detection ages that occur: quantiles of the finite ages,
    rounded outwards to 10 ms, the last edge past the oldest so it falls in a bin.

    Why quantiles: the ages a run sees depend on its detector (tens of ms on a GPU,
    600-1200 ms at Orin latency), and fixed edges put all of a slow detector's queries in
    one bin, which says nothing about how the score falls with age.
    """
    a = np.asarray(age_ms, np.float64)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return []
    q = np.quantile(a, np.linspace(0.0, 1.0, bins + 1))
    edges = np.floor(q / AGE_BIN_ROUND_MS) * AGE_BIN_ROUND_MS
    edges[-1] = np.floor(a.max() / AGE_BIN_ROUND_MS + 1) * AGE_BIN_ROUND_MS
    return [float(e) for e in np.unique(edges)]


def by_age(
    gt_cache: GroundTruthCache,
    queries: list[Tick],
    age_us: np.ndarray,
    preds: list[Boxes],
    config: DetectionConfig,
) -> list[dict]:
    """Online mAP/mATE of the queries whose answer came from a detection of each age bin
    (`age_us` per query, NaN for none; bins from `age_bins_ms`, those with fewer than three
    queries left out)."""
    age = np.asarray(age_us, np.float64) / 1e3
    rows = []
    for lo, hi in itertools.pairwise(age_bins_ms(age)):
        sel = np.flatnonzero((age >= lo) & (age < hi))
        if len(sel) < 3:
            continue
        m = detection_metrics(
            gt_cache,
            [(queries[i].scene, queries[i].t) for i in sel],
            [preds[i] for i in sel],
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
