"""The error breakdown: matched pairs binned by GT speed, distance and class."""

from __future__ import annotations

import numpy as np

from lasp.shared.boxes import Boxes
from lasp.shared.classes import CLASS_INDEX
from lasp.shared.metrics.breakdown import displacement_by_speed, error_breakdown
from lasp.shared.metrics.detection import concat_boxes


def boxes(xy: list[tuple[float, float]], v: list[tuple[float, float]], label: str,
          score: float = 0.9) -> Boxes:
    n = len(xy)
    return Boxes(
        center=np.c_[np.asarray(xy, float), np.zeros(n)], size=np.ones((n, 3)),
        yaw=np.zeros(n), velocity=np.asarray(v, float).reshape(n, 2),
        label=np.full(n, CLASS_INDEX[label]), score=np.full(n, score),
        attribute=np.full(n, -1),
    )


def test_speed_errors_of_moving_and_static_objects_are_told_apart() -> None:
    # frame 0: a car at 5 m/s seen at 4 m/s, 0.5 m off; a static cone seen static
    gt0 = concat_boxes([boxes([(10, 0)], [(5, 0)], "car"),
                        boxes([(0, 25)], [(0, 0)], "traffic_cone")])
    pr0 = concat_boxes([boxes([(10.5, 0)], [(4, 0)], "car"),
                        boxes([(0, 25.2)], [(0, 0)], "traffic_cone"),
                        boxes([(30, 30)], [(0, 0)], "car", score=0.1)])  # under the floor
    # frame 1: the same car, predicted standing still (the collapse this exists to show)
    gt1 = boxes([(12, 0)], [(5, 0)], "car")
    pr1 = boxes([(12, 1.0)], [(0, 0)], "car")
    out = error_breakdown([gt0, gt1], [pr0, pr1], [np.zeros(2), np.zeros(2)])
    assert out["gt_pairs"] == 3
    moving = out["by_speed"]["moving > 1 m/s"]
    assert moving["pairs"] == 2
    assert np.isclose(moving["speed_err_mps"], 3.0)  # median of 1 and 5
    assert out["by_speed"]["0-0.5 m/s"]["pairs"] == 1
    assert out["by_speed"]["0-0.5 m/s"]["vel_err_mps"] == 0.0
    assert out["by_distance"]["10-20 m"]["pairs"] == 2
    assert np.isclose(out["by_distance"]["20-30 m"]["trans_err_m"], 0.2)
    assert out["by_class"]["car"]["pairs"] == 2
    assert np.isclose(out["predicted_speed"]["p50"], 0.0)


def test_a_wrong_class_or_a_far_prediction_is_no_pair() -> None:
    gt = boxes([(10, 0)], [(5, 0)], "car")
    pr = concat_boxes([boxes([(10, 0)], [(5, 0)], "truck"), boxes([(13, 0)], [(5, 0)], "car")])
    out = error_breakdown([gt], [pr], [np.zeros(2)])
    assert out["gt_pairs"] == 0 and "by_speed" not in out
    assert error_breakdown([], [], [])["gt_pairs"] == 0


def test_displacement_by_speed_counts_pairs_per_gt_speed_bin() -> None:
    # frame 0: a parked car, a cyclist at 2 m/s, a car at exactly 3 m/s (bin 3-8, edges
    # belong to the bin above) and a car of unknown speed (in no bin)
    gt0 = concat_boxes([boxes([(0, 0)], [(0, 0)], "car"),
                        boxes([(10, 0)], [(2, 0)], "bicycle"),
                        boxes([(20, 0)], [(0, 3)], "car"),
                        boxes([(40, 0)], [(np.nan, np.nan)], "car")])
    pr0 = concat_boxes([boxes([(0.1, 0)], [(0, 0)], "car"),
                        boxes([(10, 0.5)], [(2, 0)], "bicycle"),
                        boxes([(20, 1.0)], [(0, 3)], "car"),
                        boxes([(40, 0)], [(0, 0)], "car")])
    # frame 1: a truck at 12 m/s seen 1.5 m behind, one at 9 m/s missed (its box is a car),
    # and the car at 3 m/s again, 0.4 m off
    gt1 = concat_boxes([boxes([(0, 0)], [(12, 0)], "truck"),
                        boxes([(0, 30)], [(9, 0)], "truck"),
                        boxes([(20, 0)], [(0, 3)], "car")])
    pr1 = concat_boxes([boxes([(-1.5, 0)], [(0, 0)], "truck"),
                        boxes([(0, 30)], [(9, 0)], "car"),
                        boxes([(20.4, 0)], [(0, 3)], "car")])
    out = displacement_by_speed([gt0, gt1], [pr0, pr1])
    bins = out["bins"]
    assert list(bins) == ["0-1 m/s", "1-3 m/s", "3-8 m/s", "8+ m/s"]
    assert [(b["gt"], b["pairs"]) for b in bins.values()] == [(1, 1), (1, 1), (2, 2), (2, 1)]
    assert np.isclose(bins["0-1 m/s"]["median_m"], 0.1)
    assert np.isclose(bins["1-3 m/s"]["mean_m"], 0.5)
    assert np.isclose(bins["3-8 m/s"]["median_m"], 0.7)  # of 1.0 and 0.4
    assert np.isclose(bins["3-8 m/s"]["mean_m"], 0.7)
    assert np.isclose(bins["8+ m/s"]["median_m"], 1.5) and bins["8+ m/s"]["recall"] == 0.5
    empty = displacement_by_speed([gt1], [Boxes.empty()])["bins"]["8+ m/s"]
    assert empty == {"gt": 2, "pairs": 0, "recall": 0.0, "median_m": None, "mean_m": None}
    assert displacement_by_speed([], [])["bins"]["0-1 m/s"]["recall"] is None
