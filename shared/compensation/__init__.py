"""Latency compensation: answer "the boxes at query time t" from older detections.

    comp = make_compensator("kalman")          # or zero-hold, constant-velocity, kalman-held,
                                               # trajectory
    comp.update(boxes, t0_us)                  # on every detection result
    out = comp.predict(t_query_us)             # on every tick, cheap
    comp.reset()                               # on scene change
"""

from .base import Compensator, LatestResultCompensator, us_to_s
from .constant_velocity import ConstantVelocityCompensator
from .kalman import KalmanCompensator
from .kalman_params import DEFAULT_CLASS_PARAMS, ClassParams
from .registry import METHODS, available_methods, make_compensator, method_label
from .trajectory import TrajectoryCompensator
from .zero_hold import ZeroHoldCompensator

__all__ = [
    "DEFAULT_CLASS_PARAMS",
    "METHODS",
    "ClassParams",
    "Compensator",
    "ConstantVelocityCompensator",
    "KalmanCompensator",
    "LatestResultCompensator",
    "TrajectoryCompensator",
    "ZeroHoldCompensator",
    "available_methods",
    "make_compensator",
    "method_label",
    "us_to_s",
]
