"""nuScenes detection metrics (mAP, TP errors, NDS), vectorised, agreeing with the devkit.

Follows nuscenes-devkit 1.2.0 `eval/detection/algo.py` (accumulate, calc_ap,
calc_tp), `data_classes.py` (DetectionMetrics) and `evaluate.py` (the per-class TP
exceptions) rule for rule; only the per-box Python loops are replaced by array
code (`matching.greedy_match`). Devkit behaviours kept on purpose:

* predictions are processed by score descending; equal scores by enumeration
  position descending (the devkit's `sorted(...)[::-1]`);
* a class without GT, or without any match, scores AP 0 and TP errors 1;
* per-class TP errors are NaN where undefined (cone: attr/vel/orient, barrier:
  attr/vel) and the class means skip NaN; barrier yaw has a period of pi;
* NDS = (w * mAP + sum_m max(0, 1 - mean_err_m)) / (w + 5): the *class-mean*
  errors are capped at 1, not the per-class ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..boxes import Boxes
from ..classes import CLASS_INDEX
from .config import HALF_PERIOD_CLASSES, TP_METRIC_SHORT, TP_METRICS, UNDEFINED_TP, DetectionConfig
from .filters import cap_boxes_per_sample, in_range
from .matching import devkit_rank, greedy_match

NELEM = 101  # recall sampling points, as DetectionMetricData.nelem


@dataclass(frozen=True)
class MetricCurve:
    """The devkit's DetectionMetricData: 101-point curves for one class and threshold."""

    recall: np.ndarray
    precision: np.ndarray
    confidence: np.ndarray
    errors: dict[str, np.ndarray]  # TP_METRICS name -> (101,)

    @classmethod
    def no_predictions(cls) -> MetricCurve:
        return cls(
            recall=np.linspace(0, 1, NELEM), precision=np.zeros(NELEM),
            confidence=np.zeros(NELEM), errors={m: np.ones(NELEM) for m in TP_METRICS},
        )

    @property
    def max_recall_ind(self) -> int:
        """Index of the last non-zero confidence (max recall reached); 0 if none."""
        nz = np.nonzero(self.confidence)[0]
        return int(nz[-1]) if len(nz) else 0


def calc_ap(curve: MetricCurve, min_recall: float, min_precision: float) -> float:
    """AP over recall > min_recall of precision above min_precision, normalised to [0, 1]."""
    prec = np.copy(curve.precision)[round(100 * min_recall) + 1:]
    prec -= min_precision
    prec[prec < 0] = 0
    return float(np.mean(prec)) / (1.0 - min_precision)


def calc_tp(curve: MetricCurve, min_recall: float, metric_name: str) -> float:
    """Mean of the cumulative-mean error curve from above min recall to the max recall reached."""
    first_ind = round(100 * min_recall) + 1
    last_ind = curve.max_recall_ind
    if last_ind < first_ind:
        return 1.0
    return float(np.mean(curve.errors[metric_name][first_ind:last_ind + 1]))


def _cummean(x: np.ndarray) -> np.ndarray:
    """NaN-skipping cumulative mean; all-NaN gives ones (devkit common.utils.cummean)."""
    nan = np.isnan(x)
    if nan.sum() == len(x):
        return np.ones(len(x))
    sums = np.nancumsum(x.astype(float))
    counts = np.cumsum(~nan)
    return np.divide(sums, counts, out=np.zeros_like(sums), where=counts != 0)


def _angle_diff(x: np.ndarray, y: np.ndarray, period: float) -> np.ndarray:
    diff = (x - y + period / 2) % period - period / 2
    return np.where(diff > np.pi, diff - 2 * np.pi, diff)


def _pair_errors(gt: Boxes, pred: Boxes, dist: np.ndarray, period: float) -> dict[str, np.ndarray]:
    """TP errors of matched pairs (gt[i], pred[i]); dist is their centre distance."""
    dv = pred.velocity - gt.velocity
    inter = np.prod(np.minimum(gt.size, pred.size), axis=1)
    union = np.prod(gt.size, axis=1) + np.prod(pred.size, axis=1) - inter
    attr_acc = np.where(gt.attribute < 0, np.nan, (gt.attribute == pred.attribute).astype(float))
    return {
        "trans_err": dist,
        "vel_err": np.sqrt(dv[:, 0] * dv[:, 0] + dv[:, 1] * dv[:, 1]),
        "scale_err": 1 - inter / union,
        "orient_err": np.abs(_angle_diff(gt.yaw, pred.yaw, period)),
        "attr_err": 1 - attr_acc,
    }


def _curve(
    is_tp: np.ndarray, conf: np.ndarray, npos: int, errors: dict[str, np.ndarray]
) -> MetricCurve:
    """Precision/recall/confidence/error curves from the TP flags in processing order."""
    tp = np.cumsum(is_tp).astype(float)
    fp = np.cumsum(~is_tp).astype(float)
    prec = tp / (fp + tp)
    rec = tp / float(npos)
    rec_interp = np.linspace(0, 1, NELEM)
    prec = np.interp(rec_interp, rec, prec, right=0)
    conf_i = np.interp(rec_interp, rec, conf, right=0)
    match_conf = conf[is_tp]
    out = {}
    for name in TP_METRICS:
        tmp = _cummean(errors[name])
        out[name] = np.interp(conf_i[::-1], match_conf[::-1], tmp[::-1])[::-1]
    return MetricCurve(recall=rec_interp, precision=prec, confidence=conf_i, errors=out)


def _accumulate(
    g: Boxes, g_sample: np.ndarray, p: Boxes, p_sample: np.ndarray,
    class_name: str, dist_ths: Sequence[float],
) -> dict[float, MetricCurve]:
    """The devkit's accumulate() for one class (boxes of that class only), all thresholds.

    p must be in the devkit's enumeration order (sample by sample, boxes in file
    order); that order breaks score ties.
    """
    npos = len(g)
    if npos == 0:
        return {th: MetricCurve.no_predictions() for th in dist_ths}
    rank = devkit_rank(p.score)
    match, dist = greedy_match(g.center[:, :2], g_sample, p.center[:, :2], p_sample, rank,
                               dist_ths)
    order = np.argsort(rank)
    conf = p.score[order]
    period = np.pi if class_name in HALF_PERIOD_CLASSES else 2 * np.pi
    curves = {}
    for t, th in enumerate(dist_ths):
        m = match[t, order]
        is_tp = m >= 0
        if not is_tp.any():
            curves[th] = MetricCurve.no_predictions()
            continue
        mi = order[is_tp]
        errors = _pair_errors(g.select(m[is_tp]), p.select(mi), dist[t, mi], period)
        curves[th] = _curve(is_tp, conf, npos, errors)
    return curves


@dataclass(frozen=True)
class DetectionMetrics:
    """Per-class APs and TP errors, and the summaries the devkit derives from them."""

    config: DetectionConfig
    label_aps: dict[str, dict[float, float]]
    label_tp_errors: dict[str, dict[str, float]]
    curves: dict[tuple[str, float], MetricCurve] = field(default_factory=dict, repr=False)
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def mean_dist_aps(self) -> dict[str, float]:
        return {c: float(np.mean(list(d.values()))) for c, d in self.label_aps.items()}

    @property
    def mean_ap(self) -> float:
        return float(np.mean(list(self.mean_dist_aps.values())))

    @property
    def tp_errors(self) -> dict[str, float]:
        """Class-mean of each TP error, NaN classes skipped (NaN if all are)."""
        out = {}
        for m in TP_METRICS:
            vals = np.array([self.label_tp_errors[c][m] for c in self.config.class_names])
            out[m] = float(np.nanmean(vals)) if not np.isnan(vals).all() else float("nan")
        return out

    @property
    def tp_scores(self) -> dict[str, float]:
        # Python max keeps 0.0 against NaN, as the devkit's max(0.0, score).
        return {m: max(0.0, 1.0 - e) for m, e in self.tp_errors.items()}

    @property
    def nd_score(self) -> float:
        w = self.config.mean_ap_weight
        scores = self.tp_scores
        total = float(w * self.mean_ap + np.sum(list(scores.values())))
        return total / float(w + len(scores))

    @property
    def mAP(self) -> float:
        return self.mean_ap

    @property
    def NDS(self) -> float:
        return self.nd_score

    def summary(self) -> dict[str, float]:
        """mAP, NDS and the five mean TP errors under their usual short names."""
        errs = self.tp_errors
        return {"mAP": self.mean_ap, "NDS": self.nd_score,
                **{TP_METRIC_SHORT[m]: errs[m] for m in TP_METRICS}}

    def to_dict(self) -> dict:
        """JSON-ready (NaN written as null)."""
        def clean(x: float) -> float | None:
            return None if np.isnan(x) else float(x)

        return {
            **{k: clean(v) for k, v in self.summary().items()},
            "per_class_AP": {c: clean(v) for c, v in self.mean_dist_aps.items()},
            "per_class_AP_by_threshold": {
                c: {str(th): clean(v) for th, v in d.items()} for c, d in self.label_aps.items()
            },
            "per_class_tp_errors": {
                c: {m: clean(v) for m, v in d.items()} for c, d in self.label_tp_errors.items()
            },
            "tp_scores": {m: clean(v) for m, v in self.tp_scores.items()},
            "counts": dict(self.counts),
            "config": self.config.to_dict(),
        }


def evaluate_arrays(
    gt: Boxes, gt_sample: np.ndarray, pred: Boxes, pred_sample: np.ndarray,
    config: DetectionConfig | None = None,
) -> DetectionMetrics:
    """Score flat arrays: every box tagged with the integer id of its sample.

    GT boxes of a sample keep their array order (it breaks distance ties); the
    prediction array order is the devkit's enumeration order (it breaks score ties).
    No filtering or capping happens here.
    """
    cfg = config or DetectionConfig()
    gt_sample = np.asarray(gt_sample, dtype=np.int64)
    pred_sample = np.asarray(pred_sample, dtype=np.int64)
    if gt_sample.shape != (len(gt),) or pred_sample.shape != (len(pred),):
        raise ValueError("gt_sample / pred_sample must give one sample id per box")
    if not np.isfinite(pred.score).all():
        raise ValueError("prediction scores must be finite")
    label_aps: dict[str, dict[float, float]] = {}
    label_tp: dict[str, dict[str, float]] = {}
    curves: dict[tuple[str, float], MetricCurve] = {}
    # Group boxes by class once (stable: keeps the orders that break ties), then slice.
    go = np.argsort(gt.label, kind="stable")
    po = np.argsort(pred.label, kind="stable")
    g_all, gs_all, p_all, ps_all = gt.select(go), gt_sample[go], pred.select(po), pred_sample[po]
    for name in cfg.class_names:
        c = CLASS_INDEX[name]
        g0, g1 = np.searchsorted(g_all.label, [c, c + 1])
        p0, p1 = np.searchsorted(p_all.label, [c, c + 1])
        per_th = _accumulate(g_all.select(slice(g0, g1)), gs_all[g0:g1],
                             p_all.select(slice(p0, p1)), ps_all[p0:p1], name, cfg.dist_ths)
        label_aps[name] = {
            th: calc_ap(per_th[th], cfg.min_recall, cfg.min_precision) for th in cfg.dist_ths
        }
        tp_curve = per_th[cfg.dist_th_tp]
        undefined = UNDEFINED_TP.get(name, frozenset())
        label_tp[name] = {
            m: float("nan") if m in undefined else calc_tp(tp_curve, cfg.min_recall, m)
            for m in TP_METRICS
        }
        curves.update({(name, th): cv for th, cv in per_th.items()})
    counts = {"gt_boxes": len(gt), "pred_boxes": len(pred)}
    return DetectionMetrics(cfg, label_aps, label_tp, curves, counts)


def concat_boxes(parts: Sequence[Boxes]) -> Boxes:
    """One Boxes holding all parts in order (trajectories dropped)."""
    if not parts:
        return Boxes.empty()
    return Boxes(
        center=np.concatenate([b.center for b in parts]).reshape(-1, 3),
        size=np.concatenate([b.size for b in parts]).reshape(-1, 3),
        yaw=np.concatenate([b.yaw for b in parts]),
        velocity=np.concatenate([b.velocity for b in parts]).reshape(-1, 2),
        label=np.concatenate([b.label for b in parts]).astype(np.int64),
        score=np.concatenate([b.score for b in parts]).astype(np.float64),
        attribute=np.concatenate([b.attribute for b in parts]).astype(np.int64),
    )


def flatten(
    samples: Sequence[Boxes], order: Sequence[int] | None = None
) -> tuple[Boxes, np.ndarray]:
    """Concatenate per-sample boxes (in `order` of sample indices) and their sample ids."""
    idx = np.arange(len(samples)) if order is None else np.asarray(order, dtype=np.int64)
    parts = [samples[i] for i in idx]
    sample = np.repeat(idx, [len(b) for b in parts]) if parts else np.zeros(0, np.int64)
    return concat_boxes(parts), sample.astype(np.int64)


def _ego_dist(boxes: Boxes, ego_xy: np.ndarray) -> np.ndarray:
    """Per-box BEV distance from its sample's ego position (ego_xy per box)."""
    dx = boxes.center[:, 0] - ego_xy[:, 0]
    dy = boxes.center[:, 1] - ego_xy[:, 1]
    return np.sqrt(dx**2 + dy**2)


def evaluate_detection(
    gt: Sequence[Boxes],
    pred: Sequence[Boxes],
    config: DetectionConfig | None = None,
    *,
    ego_xy: np.ndarray | None = None,
    gt_num_pts: Sequence[np.ndarray] | None = None,
    pred_sample_order: Sequence[int] | None = None,
    on_excess: Literal["error", "truncate"] = "error",
    sample_tokens: Sequence[str] | None = None,
) -> DetectionMetrics:
    """nuScenes detection metrics of per-sample predictions against per-sample GT.

    gt[i] and pred[i] belong to the same sample (an empty Boxes where there are none).
    ego_xy (S, 2): ego position per sample; if given, boxes beyond their class range
    are dropped from both sides, as the devkit does. gt_num_pts: lidar+radar points
    per GT box (-1 unknown); if given, GT with zero points is dropped.
    pred_sample_order: the order in which the prediction file listed the samples
    (the devkit breaks score ties by it); default: sample order.
    on_excess: more than `max_boxes_per_sample` predictions in a sample is an
    error (as the devkit) or truncates to the highest scores.
    sample_tokens: names of the samples, only for error messages.
    """
    cfg = config or DetectionConfig()
    if len(gt) != len(pred):
        raise ValueError(f"{len(gt)} GT samples but {len(pred)} prediction samples")
    pred = cap_boxes_per_sample(pred, cfg.max_boxes_per_sample, on_excess, sample_tokens)
    g, gs = flatten(gt)
    p, ps = flatten(pred, pred_sample_order)
    # The devkit's filters as masks over all boxes at once (range: GT and predictions).
    keep_g = np.ones(len(g), dtype=bool)
    if gt_num_pts is not None:
        if [len(n) for n in gt_num_pts] != [len(b) for b in gt]:
            raise ValueError("gt_num_pts needs one count per GT box of each sample")
        if len(g):
            keep_g &= np.concatenate([np.asarray(n).reshape(-1) for n in gt_num_pts]) != 0
    if ego_xy is not None:
        ego_xy = np.asarray(ego_xy, dtype=np.float64)
        if ego_xy.shape != (len(gt), 2):
            raise ValueError(f"ego_xy has shape {ego_xy.shape}, expected ({len(gt)}, 2)")
        keep_g &= in_range(g, _ego_dist(g, ego_xy[gs]), cfg.class_range)
        keep_p = in_range(p, _ego_dist(p, ego_xy[ps]), cfg.class_range)
        p, ps = p.select(keep_p), ps[keep_p]
    g, gs = g.select(keep_g), gs[keep_g]
    metrics = evaluate_arrays(g, gs, p, ps, cfg)
    metrics.counts["samples"] = len(gt)
    return metrics
