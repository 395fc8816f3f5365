"""The compensator contract and the bookkeeping every method shares.

A compensator holds the latest detection result (boxes in the global frame at
data time t0) and answers "the boxes at query time t_q" at once. Interface
times are int64 microseconds, as everywhere on the bus; internally seconds.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Protocol, runtime_checkable

import numpy as np

from ..boxes import Boxes

US_PER_S = 1_000_000


def us_to_s(t_us: int) -> float:
    """Microseconds (int64 on the bus) to float seconds for the maths."""
    return int(t_us) / US_PER_S


@runtime_checkable
class Compensator(Protocol):
    """What a compensator service drives: reset on scene change, update on a
    detection result, predict on every tick."""

    name: str
    stale_updates: int  # results refused as older than the one held

    def reset(self) -> None:
        """Forget everything (scene change, loop, end of stream)."""

    def update(self, boxes: Boxes, t0_us: int) -> None:
        """Take a new detection result for a frame of data time `t0_us`."""

    def predict(self, t_query_us: int) -> Boxes:
        """The boxes at `t_query_us`; cheap (no association, no filtering)."""

    @property
    def data_time_us(self) -> int | None:
        """Data time of the newest detection result taken, or None."""


class InOrder:
    """Refuses a result older than the one held (out-of-order arrival, e.g. two workers):
    the newest data time is always the better basis. Refusals are counted in
    `stale_updates`, which the compensator service reports as drops."""

    stale_updates: int = 0

    @property
    def data_time_us(self) -> int | None:
        raise NotImplementedError

    def _stale(self, t0_us: int) -> bool:
        held = self.data_time_us
        if held is not None and t0_us < held:
            self.stale_updates += 1
            return True
        return False


class LatestResultCompensator(InOrder):
    """Base for the stateless methods: keep the newest result, precompute on
    update so that `predict` is a handful of vectorised numpy operations.

    Results older than the one held (out-of-order arrival, e.g. two workers)
    are not taken: the newest data time is always the better basis. They are
    counted in `stale_updates` so a service can export the figure.
    """

    name = "base"

    def __init__(self) -> None:
        self.stale_updates = 0
        self.reset()

    def reset(self) -> None:
        self._boxes: Boxes | None = None
        self._t0_us: int | None = None

    @property
    def data_time_us(self) -> int | None:
        return self._t0_us

    def update(self, boxes: Boxes, t0_us: int) -> None:
        t0_us = int(t0_us)
        if self._stale(t0_us):
            return
        self._prepare(boxes)  # may raise ValueError; then the held state is unchanged
        self._boxes = boxes
        self._t0_us = t0_us

    def predict(self, t_query_us: int) -> Boxes:
        if self._boxes is None or self._t0_us is None:
            return Boxes.empty()
        if len(self._boxes) == 0:
            return self._boxes
        tau = (int(t_query_us) - self._t0_us) / US_PER_S
        return self._answer(self._boxes, tau)

    def _prepare(self, boxes: Boxes) -> None:
        """Precompute per-result state (default: none)."""

    def _answer(self, boxes: Boxes, tau: float) -> Boxes:
        raise NotImplementedError


def moved(
    boxes: Boxes,
    xy: np.ndarray,
    yaw: np.ndarray,
    velocity: np.ndarray,
    tau: float,
) -> Boxes:
    """`boxes` advanced by `tau` seconds: new x, y, yaw, velocity; z, size,
    class, score and attribute kept. Trajectories, if any, stay the same
    global waypoints with their times re-based to the new data time
    (`traj_times - tau`; past waypoints get negative times), so the result
    still honours the `Boxes` contract at t0 + tau."""
    center = boxes.center.copy()
    center[:, :2] = xy
    traj_times = None if boxes.traj_times is None else boxes.traj_times - tau
    return replace(boxes, center=center, yaw=yaw, velocity=velocity, traj_times=traj_times)
