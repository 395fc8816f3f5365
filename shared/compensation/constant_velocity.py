"""Constant velocity: move each centre by the detector's velocity times the age."""

from __future__ import annotations

from ..boxes import Boxes
from .base import LatestResultCompensator, moved


class ConstantVelocityCompensator(LatestResultCompensator):
    """x, y advance by velocity × (t_q − t0); z, yaw and velocity are kept.

    Yaw is not turned: the detector gives no yaw rate, and turning it towards
    the velocity would flip the heading of reversing vehicles and make the
    yaw of slow or sideways-walking objects follow velocity noise.
    """

    name = "constant-velocity"

    def _answer(self, boxes: Boxes, tau: float) -> Boxes:
        xy = boxes.center[:, :2] + boxes.velocity * tau
        return moved(boxes, xy, boxes.yaw, boxes.velocity, tau)
