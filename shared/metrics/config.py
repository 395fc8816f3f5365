"""Evaluation settings of the nuScenes detection benchmark (devkit `detection_cvpr_2019`).

Kept as one frozen value so a run report can state exactly what it was scored with,
and so a test can vary one knob without touching the others.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from ..classes import CLASS_RANGE_M, DETECTION_CLASSES

# The devkit's TP_METRICS, in its order, and the names its summary prints.
TP_METRICS: tuple[str, ...] = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
TP_METRIC_SHORT: dict[str, str] = {
    "trans_err": "mATE",
    "scale_err": "mASE",
    "orient_err": "mAOE",
    "vel_err": "mAVE",
    "attr_err": "mAAE",
}

# Per-class TP errors the devkit does not compute (set to NaN, ignored in the means).
UNDEFINED_TP: dict[str, frozenset[str]] = {
    "traffic_cone": frozenset({"attr_err", "vel_err", "orient_err"}),
    "barrier": frozenset({"attr_err", "vel_err"}),
}

# Classes whose orientation is only defined up to 180 degrees.
HALF_PERIOD_CLASSES: frozenset[str] = frozenset({"barrier"})


@dataclass(frozen=True)
class DetectionConfig:
    """What the devkit's DetectionConfig holds, with the CVPR 2019 values as defaults.

    `class_names` defaults to all ten classes, as in the devkit (which cannot drop a
    class: a class without ground truth scores AP 0 and TP errors 1). A subset is
    allowed for project use and is then what mAP / NDS average over.
    """

    class_range: Mapping[str, float] = field(default_factory=lambda: dict(CLASS_RANGE_M))
    dist_ths: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    dist_th_tp: float = 2.0
    min_recall: float = 0.1
    min_precision: float = 0.1
    max_boxes_per_sample: int = 500
    mean_ap_weight: float = 5.0
    class_names: tuple[str, ...] = DETECTION_CLASSES

    def __post_init__(self) -> None:
        if self.dist_th_tp not in self.dist_ths:
            raise ValueError("dist_th_tp must be one of dist_ths")
        if not 0 <= self.min_precision < 1 or not 0 <= self.min_recall <= 1:
            raise ValueError("min_precision must be in [0, 1) and min_recall in [0, 1]")
        unknown = set(self.class_names) - set(DETECTION_CLASSES)
        if unknown:
            raise ValueError(f"unknown detection classes: {sorted(unknown)}")

    def to_dict(self) -> dict:
        return {
            "class_range": dict(self.class_range),
            "dist_fcn": "center_distance",
            "dist_ths": list(self.dist_ths),
            "dist_th_tp": self.dist_th_tp,
            "min_recall": self.min_recall,
            "min_precision": self.min_precision,
            "max_boxes_per_sample": self.max_boxes_per_sample,
            "mean_ap_weight": self.mean_ap_weight,
            "class_names": list(self.class_names),
        }
