"""What the memory does, frame by frame: which query group finds each object, and how far
the propagated anchors move against how far their objects really moved.

Streams a checkpoint over a dataset as `evaluate` does (same schedules). Per frame:
- each decoded box (score >= `score_floor`) is attributed to its query group: `new`
  (learned reference points), `proposal` (dense heatmap peaks) or `propagated` (from
  the memory), and matched greedily by score to the visible ground truth of its class
  within `match_m` (BEV): the true positives of each group;
- each usable propagated memory entry that scored >= `score_floor` is tied to the
  ground-truth object nearest its centre at its own time (within `match_m`); where that
  object is still annotated now, the anchor's displacement (velocity x Δt, what the
  model moved it by) is compared with the object's true displacement over the same Δt,
  in the current ego frame, per GT speed bin.
"""

from __future__ import annotations

import numpy as np
import torch

from ..data.reader import Dataset, GroundTruth
from ..geometry import invert_pose
from ..model import LASPDetector, make_batch
from ..model.decode import ranked_queries
from ..model.memory import MemoryQueue
from ..model.temporal import propagate_reference
from .evaluate import IntervalSpec
from .sampling import frame_period_ms

GROUPS = ("new", "proposal", "propagated")
SPEED_BINS = ((0.0, 1.0), (1.0, 3.0), (3.0, 8.0), (8.0, float("inf")))


def speed_bin_label(lo: float, hi: float) -> str:
    return f">{lo:g} m/s" if not np.isfinite(hi) else f"{lo:g}-{hi:g} m/s"


def query_groups(model: LASPDetector, index: torch.Tensor) -> np.ndarray:
    """The group (index into GROUPS) of each matching-query index."""
    cfg = model.cfg
    idx = index.cpu().numpy()
    return np.where(idx < cfg.num_queries, 0, np.where(idx < cfg.num_current, 1, 2))


def match_true_positives(centres: np.ndarray, labels: np.ndarray, gt: GroundTruth,
                         match_m: float) -> np.ndarray:
    """(n,) bool: boxes (best first) matched greedily to unmatched visible GT of their class."""
    seen = np.asarray(gt.num_pts).reshape(-1) != 0
    g_xy, g_label = gt.boxes.center[seen, :2], gt.boxes.label[seen]
    dist = np.linalg.norm(centres[:, None, :2] - g_xy[None], axis=-1)
    dist[labels[:, None] != g_label[None]] = np.inf
    taken = np.zeros(len(g_xy), bool)
    hit = np.zeros(len(centres), bool)
    for i in range(len(centres)):  # greedy in score order, as the devkit's matching
        row = np.where(taken, np.inf, dist[i])
        j = int(np.argmin(row)) if len(row) else -1
        if j >= 0 and row[j] <= match_m:
            taken[j] = hit[i] = True
    return hit


def anchor_errors(model: LASPDetector, memory: MemoryQueue, now_us: int, now_pose: np.ndarray,
                  past: dict[int, GroundTruth], gt_now: GroundTruth, score_floor: float,
                  match_m: float) -> list[tuple[float, float, float]]:
    """(GT speed, |true displacement|, |anchor - true displacement|, |true|·(anchor cover))
    for each propagated entry tied to an object annotated then and now."""
    cfg = model.cfg
    p = cfg.num_propagated
    ts = torch.tensor([now_us])
    pose = torch.from_numpy(now_pose)[None]
    dt, rel, usable = memory.motion(ts, pose, cfg.memory_max_age_s)
    moved, _ = propagate_reference(memory.ref, memory.velocity, dt, rel, True)
    held, _ = propagate_reference(memory.ref, memory.velocity, dt, rel, False)
    if not model.temporal.use_velocity:  # `none` moves anchors by ego motion only
        moved = held
    pred = (moved - held)[0, :p, :2].numpy()
    keep = (usable[0, :p] & (memory.score[0, :p] >= score_floor)).numpy()
    now_by_instance = {int(i): k for k, i in enumerate(gt_now.instance)}
    inv_now = invert_pose(now_pose)
    out = []
    for e in np.flatnonzero(keep):
        then = past.get(int(memory.timestamp[0, e]))
        if then is None:
            continue
        pose_then = memory.ego_pose[0, e].numpy()
        centre = pose_then[:3, :3] @ memory.ref[0, e].double().numpy() + pose_then[:3, 3]
        d = np.linalg.norm(then.boxes.center[:, :2] - centre[:2], axis=1)
        if not len(d) or d.min() > match_m:
            continue
        inst = int(then.instance[int(np.argmin(d))])
        k_now = now_by_instance.get(inst)
        if k_now is None:
            continue
        k_then = int(np.flatnonzero(then.instance == inst)[0])
        true_g = gt_now.boxes.center[k_now] - then.boxes.center[k_then]
        true = (inv_now[:3, :3] @ true_g)[:2]
        speed = float(np.linalg.norm(gt_now.boxes.velocity[k_now]))
        norm = float(np.linalg.norm(true))
        cover = float(pred[e] @ true / norm) if norm > 1e-6 else float("nan")
        out.append((speed, norm, float(np.linalg.norm(pred[e] - true)), cover))
    return out


def memory_diagnostics(model: LASPDetector, ds: Dataset, spec: IntervalSpec, seed: int = 0,
                       score_floor: float = 0.3, match_m: float = 2.0) -> dict:
    """Query-group true positives and anchor displacement errors over `spec`'s schedule."""
    model.eval()
    frame_ms = frame_period_ms(ds)
    rng = np.random.default_rng([seed, 0])  # evaluate's generator of its first spec
    boxes = {g: 0 for g in GROUPS}
    hits = {g: 0 for g in GROUPS}
    anchors: list[tuple[float, float, float, float]] = []
    frames = 0
    for scene in ds.scenes:
        memory = None
        past: dict[int, GroundTruth] = {}
        for frame in spec.schedule(scene.frames, frame_ms, rng):
            gt = ds.ground_truth(frame)
            batch = make_batch([frame], model.cfg)
            if memory is not None:
                anchors += anchor_errors(model, memory, frame.timestamp, frame.ego_to_global,
                                         past, gt, score_floor, match_m)
            out, memory = model.step(batch, memory)
            past[frame.timestamp] = gt
            rows = ranked_queries(out, 0, score_floor)
            group = query_groups(model, rows)
            code = out.code[-1, 0, rows].float()
            label = out.logits[-1, 0, rows].float().argmax(-1).numpy()
            pose = np.asarray(frame.ego_to_global, np.float64)
            centre = code[:, :3].double().numpy() @ pose[:3, :3].T + pose[:3, 3]
            hit = match_true_positives(centre, label, gt, match_m)
            for g, name in enumerate(GROUPS):
                boxes[name] += int((group == g).sum())
                hits[name] += int((hit & (group == g)).sum())
            frames += 1
    total_hits = sum(hits.values())
    groups = {g: {"boxes": boxes[g], "true_positives": hits[g],
                  "precision": hits[g] / boxes[g] if boxes[g] else None,
                  "share_of_true_positives": hits[g] / total_hits if total_hits else None}
              for g in GROUPS}
    arr = np.asarray(anchors, np.float64).reshape(-1, 4)
    by_speed = {}
    for lo, hi in SPEED_BINS:
        sel = arr[(arr[:, 0] >= lo) & (arr[:, 0] < hi)]
        by_speed[speed_bin_label(lo, hi)] = {
            "entries": len(sel),
            "true_disp_m": _median(sel[:, 1]), "anchor_error_m": _median(sel[:, 2]),
            "held_error_m": _median(sel[:, 1]),  # not moving at all errs by the true shift
            "covered_fraction": _median(sel[:, 3] / np.maximum(sel[:, 1], 1e-6)),
        }
    return {"interval": spec.label, "seed": seed, "frames": frames, "score_floor": score_floor,
            "match_m": match_m, "groups": groups, "anchors_by_speed": by_speed}


def _median(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if len(x) else None


def format_diagnostics(report: dict) -> str:
    """Two small tables: true positives by query group; anchor displacement by GT speed."""
    lines = [f"query groups ({report['interval']}, {report['frames']} frames, boxes scoring "
             f">= {report['score_floor']}, matched within {report['match_m']} m):",
             f"  {'group':<12}{'boxes':>8}{'TP':>8}{'precision':>11}{'TP share':>10}"]
    for g, r in report["groups"].items():
        prec = "-" if r["precision"] is None else f"{r['precision']:.3f}"
        share = "-" if r["share_of_true_positives"] is None else \
            f"{r['share_of_true_positives']:.3f}"
        lines.append(f"  {g:<12}{r['boxes']:>8}{r['true_positives']:>8}{prec:>11}{share:>10}")
    lines += ["propagated anchors against the true displacement (medians):",
              f"  {'GT speed':<12}{'entries':>8}{'true m':>8}{'error m':>9}{'held m':>8}"
              f"{'covered':>9}"]
    cells: dict[str, str] = {}
    for label, r in report["anchors_by_speed"].items():
        for k in ("true_disp_m", "anchor_error_m", "held_error_m", "covered_fraction"):
            cells[k] = "-" if r[k] is None else f"{r[k]:.2f}"
        lines.append(f"  {label:<12}{r['entries']:>8}{cells['true_disp_m']:>8}"
                     f"{cells['anchor_error_m']:>9}{cells['held_error_m']:>8}"
                     f"{cells['covered_fraction']:>9}")
    return "\n".join(lines)
