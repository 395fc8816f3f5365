"""The error breakdown: matched pairs binned by GT speed, distance and class."""

from __future__ import annotations

import numpy as np

from lasp.shared.boxes import Boxes
from lasp.shared.classes import CLASS_INDEX
from lasp.shared.metrics.breakdown import error_breakdown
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
