"""Offline evaluation of a LASP checkpoint at regular and at irregular frame intervals.

The model streams through each scene (memory kept, reset at the scene's start)
over the frames a detector of a given latency would have taken: every k-th sweep
for a fixed interval, or gaps drawn from a platform latency profile (Orin-like)
for an irregular one. Each output is scored at its own frame time with the
scorer's metric code (`GroundTruthCache` / `scored_classes` of shared/scoring/ground_truth.py,
`detection_metrics` of shared/scoring/detection.py, so the numbers mean what the benchmark's
offline numbers mean) and its trajectories by minADE / minFDE against the GT futures.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from ..boxes import Boxes
from ..data.frames import Frame
from ..data.reader import Dataset
from ..metrics import DetectionConfig
from ..metrics.breakdown import error_breakdown
from ..metrics.trajectory import evaluate_trajectories
from ..model import LASPDetector, decode_boxes, make_batch
from ..scoring.detection import detection_metrics
from ..scoring.ground_truth import GroundTruthCache, scored_classes
from .sampling import IntervalConfig, frame_period_ms


@dataclass(frozen=True)
class IntervalSpec:
    """A fixed interval (ms, rounded to whole sweeps) or a latency profile (irregular)."""

    label: str
    fixed_ms: float | None = None
    profile: str | None = None

    @classmethod
    def parse(cls, text: str) -> IntervalSpec:
        """'83' / '250' -> fixed; anything else -> a profile name or path (e.g. 'orin')."""
        try:
            ms = float(text)
        except ValueError:
            from ..profiles import load_profile

            load_profile(text)  # fail now, with the profile loader's message
            return cls(label=f"profile:{text}", profile=text)
        if ms <= 0:
            raise ValueError(f"--interval-ms {text}: must be > 0")
        return cls(label=f"fixed:{ms:g}ms", fixed_ms=ms)

    def schedule(self, frames: list[Frame], frame_ms: float, rng: np.random.Generator
                 ) -> list[Frame]:
        """The frames of one scene this interval takes, starting at its first."""
        if not frames:
            return []
        if self.fixed_ms is not None:
            return frames[:: max(1, round(self.fixed_ms / frame_ms))]
        ivs = IntervalConfig(profile=self.profile, min_gap=1, max_gap=max(1, len(frames)))
        gaps = ivs.draw_gaps(rng, len(frames), frame_ms)
        idx = np.r_[0, np.cumsum(gaps)]
        return [frames[i] for i in idx[idx < len(frames)]]


def predict_scene(model: LASPDetector, frames: list[Frame], score_threshold: float,
                  precision: str = "fp32", carry_memory: bool = True) -> list[Boxes]:
    """Stream the model over frames (memory carried from the first), global boxes each;
    without `carry_memory` every frame starts from an empty memory (no propagated
    queries, no velocity cue): the model as a single-frame detector."""
    memory = None
    out: list[Boxes] = []
    for frame in frames:
        batch = make_batch([frame], model.cfg)
        res, memory = model.step(batch, memory if carry_memory else None, precision)
        out.append(decode_boxes(res, model.cfg.traj_times, score_threshold=score_threshold,
                                motion_gate=model.cfg.motion_gate))
    return out


def evaluate(
    model: LASPDetector,
    ds: Dataset,
    specs: list[IntervalSpec],
    seed: int = 0,
    score_threshold: float = 0.0,
    precision: str = "fp32",
    carry_memory: bool = True,
) -> dict:
    """Metrics per interval spec: nuScenes detection metrics + minADE/minFDE + timing;
    `carry_memory=False` evaluates every frame alone (what the temporal path is worth)."""
    model.eval()
    frame_ms = frame_period_ms(ds)
    gt_cache = GroundTruthCache(ds)
    report: dict = {"frame_ms": frame_ms, "scenes": [s.name for s in ds.scenes],
                    "precision": precision, "memory": carry_memory, "intervals": {}}
    for n, spec in enumerate(specs):
        rng = np.random.default_rng([seed, n])
        keys: list[tuple[str, int]] = []
        preds: list[Boxes] = []
        gaps: list[np.ndarray] = []
        t0 = time.perf_counter()
        for scene in ds.scenes:
            taken = spec.schedule(scene.frames, frame_ms, rng)
            preds += predict_scene(model, taken, score_threshold, precision, carry_memory)
            keys += [(f.scene_token, f.timestamp) for f in taken]
            gaps.append(np.diff([f.timestamp for f in taken]) / 1e3)
        seconds = time.perf_counter() - t0
        classes = scored_classes(gt_cache, keys)
        entry: dict = {"frames": len(keys), "classes": list(classes),
                       "ms_per_frame": 1e3 * seconds / max(1, len(keys))}
        all_gaps = np.concatenate(gaps) if gaps else np.zeros(0)
        entry["interval_ms"] = ({"mean": float(all_gaps.mean()), "min": float(all_gaps.min()),
                                 "max": float(all_gaps.max())} if len(all_gaps) else None)
        if classes:
            entry |= detection_metrics(gt_cache, keys, preds, DetectionConfig(class_names=classes))
        else:
            entry["error"] = "no ground truth in range at any evaluated frame"
        times = np.asarray(model.cfg.traj_times, np.float64)
        gts = [gt_cache.with_future(s, t, times) for s, t in keys]
        pairs = [(g, p) for g, p in zip(gts, preds, strict=True) if g is not None]
        traj = evaluate_trajectories([g for g, _ in pairs], [p for _, p in pairs]).to_dict()
        entry["minADE"] = traj["minADE"]
        entry["minFDE"] = traj["minFDE"]
        entry["trajectory"] = traj
        entry["breakdown"] = _breakdown(gt_cache, keys, preds)
        report["intervals"][spec.label] = entry
    return report


def _breakdown(gt_cache: GroundTruthCache, keys: list[tuple[str, int]], preds: list[Boxes],
               radius_m: float = 50.0) -> dict:
    """Matched-pair errors by GT speed, distance and class (GT within radius_m of the ego)."""
    gts, egos, kept = [], [], []
    for (scene, t), pred in zip(keys, preds, strict=True):
        got = gt_cache.get(scene, t)
        if got is None:
            continue
        boxes, _, ego = got
        near = np.hypot(*(boxes.center[:, :2] - ego).T) <= radius_m
        gts.append(boxes.select(near))
        egos.append(ego)
        kept.append(pred)
    return error_breakdown(gts, kept, egos)


def format_breakdown(report: dict) -> str:
    """Median errors of matched pairs by GT speed and by distance, per interval spec."""
    lines = []
    for label, e in report["intervals"].items():
        b = e.get("breakdown") or {}
        speeds = b.get("predicted_speed") or {}
        lines.append(f"{label}: {b.get('gt_pairs', 0)} matched pairs (<= {b.get('match_m')} m, "
                     f"score >= {b.get('score_floor')}); predicted speed p50/p90/p99 "
                     + "/".join(f"{speeds[k]:.2f}" for k in ("p50", "p90", "p99") if k in speeds)
                     + " m/s")
        for group, cols in (("by_speed", ("vel_err_mps", "speed_err_mps", "pred_speed_mps")),
                            ("by_distance", ("trans_err_m", "vel_err_mps"))):
            for row, vals in (b.get(group) or {}).items():
                cells = " ".join(f"{c}={vals[c]:.2f}" if vals[c] is not None else f"{c}=-"
                                 for c in cols)
                lines.append(f"  {group[3:]:<9}{row:<16}{vals['pairs']:>7} pairs  {cells}")
    return "\n".join(lines)


def format_table(report: dict) -> str:
    """A compact text table of an `evaluate` report."""
    cols = ("mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE", "minADE", "minFDE")
    head = f"{'interval':<22}{'frames':>7}" + "".join(f"{c:>8}" for c in cols)
    lines = [head, "-" * len(head)]
    for label, e in report["intervals"].items():
        def f(x: object) -> str:
            return f"{x:8.3f}" if isinstance(x, float) and np.isfinite(x) else f"{'-':>8}"

        lines.append(f"{label:<22}{e['frames']:>7}" + "".join(f(e.get(c)) for c in cols))
    if not report.get("memory", True):
        lines.append("(every frame alone: memory reset each frame, no temporal path)")
    if report.get("ablate"):
        lines.append(f"(masked out of every frame: {', '.join(report['ablate'])})")
    return "\n".join(lines)


def set_threads(threads: int | None) -> int:
    """torch threads: the given count, else the CPUs this process may use (at least 1)."""
    import os

    n = threads or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1)
    n = max(1, int(n))
    torch.set_num_threads(n)
    return n
