"""Scoring: nuScenes detection metrics, trajectory metrics, results files.

Public entry points:
    evaluate_detection(gt, pred, config) -> DetectionMetrics   (per-sample Boxes)
    evaluate_arrays(gt, gt_sample, pred, pred_sample, config)  (flat arrays)
    greedy_match(...)                                          (the devkit matcher)
    trajectory_errors / evaluate_trajectories                  (minADE, minFDE, miss rate)
    load_results / write_results                               (nuScenes results JSON)
"""

from .config import TP_METRICS, DetectionConfig
from .detection import (
    DetectionMetrics,
    MetricCurve,
    calc_ap,
    calc_tp,
    evaluate_arrays,
    evaluate_detection,
    flatten,
)
from .filters import (
    TooManyBoxesError,
    cap_boxes_per_sample,
    filter_bike_racks,
    filter_by_ego_distance,
    filter_by_range,
    filter_zero_points,
    in_range,
)
from .matching import devkit_rank, greedy_match

__all__ = [
    "TP_METRICS",
    "DetectionConfig",
    "DetectionMetrics",
    "MetricCurve",
    "TooManyBoxesError",
    "calc_ap",
    "calc_tp",
    "cap_boxes_per_sample",
    "devkit_rank",
    "evaluate_arrays",
    "evaluate_detection",
    "filter_bike_racks",
    "filter_by_ego_distance",
    "filter_by_range",
    "filter_zero_points",
    "flatten",
    "greedy_match",
    "in_range",
]
