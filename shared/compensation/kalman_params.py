"""Per-class tuning of the Kalman tracker (gates, measurement and process noise).

Values are engineering defaults for camera-only detections at 2-12 Hz: gates
follow CenterPoint's per-class association distances, noise reflects what camera
detectors typically get wrong (depth more than anything, pedestrian heading
barely at all). The velocity noise is twice the first guess: a detector's
velocity of a moving object is far worse than of a standing one (LASP's is ~0
for standing objects and off by 2-3 m/s for those at 3-8 m/s), and the standing
hypothesis (`motion_test.py`) now takes the standing ones; x2 was chosen with
`bench/tune_kalman.py --set vel_scale=1,2` on runs of worlds the benchmark does
not score (docs/training_log.md, "The tracker's motion test"). Override any of them through
`KalmanCompensator(class_params={"car": {"gate_m": 3.0}, ...})`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from ..classes import CLASS_INDEX, DETECTION_CLASSES


@dataclass(frozen=True)
class ClassParams:
    gate_m: float  # max BEV centre distance (prediction to detection) to associate
    pos_std_m: float  # detector centre noise
    yaw_std_rad: float  # detector heading noise (after the ±pi flip fix)
    vel_std_mps: float  # detector velocity noise, per axis
    accel_std_mps2: float  # process noise: linear acceleration
    yaw_accel_std_radps2: float  # process noise: change of yaw rate


DEFAULT_CLASS_PARAMS: dict[str, ClassParams] = {
    "car": ClassParams(4.0, 0.5, 0.2, 2.0, 3.0, 0.6),
    "truck": ClassParams(4.0, 0.8, 0.2, 2.0, 2.0, 0.4),
    "bus": ClassParams(5.5, 1.0, 0.2, 2.0, 2.0, 0.3),
    "trailer": ClassParams(3.0, 1.0, 0.2, 2.0, 2.0, 0.3),
    "construction_vehicle": ClassParams(3.0, 1.0, 0.3, 2.0, 1.0, 0.3),
    "pedestrian": ClassParams(1.5, 0.3, 0.8, 1.0, 1.5, 1.5),
    "motorcycle": ClassParams(4.0, 0.5, 0.3, 2.0, 4.0, 1.0),
    "bicycle": ClassParams(3.0, 0.4, 0.3, 1.6, 2.5, 1.0),
    "traffic_cone": ClassParams(1.0, 0.2, 1.5, 0.6, 0.1, 0.1),
    "barrier": ClassParams(1.0, 0.3, 0.3, 0.6, 0.1, 0.1),
}


def class_table(overrides: dict[str, dict | ClassParams] | None = None) -> dict[str, np.ndarray]:
    """Per-label arrays (len(DETECTION_CLASSES),) of every parameter, for
    vectorised lookup by label; `overrides` maps class name to a ClassParams or
    a dict of its fields."""
    params = dict(DEFAULT_CLASS_PARAMS)
    for name, value in (overrides or {}).items():
        if name not in CLASS_INDEX:
            raise ValueError(f"unknown class {name!r}")
        params[name] = value if isinstance(value, ClassParams) else replace(params[name], **value)
    return {
        f.name: np.array([getattr(params[c], f.name) for c in DETECTION_CLASSES], np.float64)
        for f in fields(ClassParams)
    }
