"""Zero-hold: the latest detections as they are (the streaming baseline)."""

from __future__ import annotations

from ..boxes import Boxes
from .base import LatestResultCompensator


class ZeroHoldCompensator(LatestResultCompensator):
    """Answers with the newest detection result unchanged, whatever the query
    time: the very `Boxes` object given to `update` (treat it as read-only)."""

    name = "zero-hold"

    def _answer(self, boxes: Boxes, tau: float) -> Boxes:
        return boxes
