"""A batch of 3D boxes in the global frame, as numpy arrays (no Python objects per box).

The detector, compensators and scorer all pass `Boxes`; messages carry its
arrays as they are. Trajectories are optional: (N, modes, steps, 2) global x, y
at `traj_times` seconds after the boxes' data time, with mode probabilities.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .classes import DETECTION_CLASSES


@dataclass(frozen=True)
class Boxes:
    center: np.ndarray  # (N, 3) float64, metres, global frame
    size: np.ndarray  # (N, 3) float64, (w, l, h) metres
    yaw: np.ndarray  # (N,) float64, rad, global frame
    velocity: np.ndarray  # (N, 2) float64, m/s, global frame
    label: np.ndarray  # (N,) int64, index into DETECTION_CLASSES
    score: np.ndarray  # (N,) float64 in [0, 1]
    attribute: np.ndarray  # (N,) int64, index into ATTRIBUTES or -1
    traj: np.ndarray | None = None  # (N, M, S, 2) float64 global x, y
    traj_prob: np.ndarray | None = None  # (N, M) float64, rows sum to 1
    traj_times: np.ndarray | None = None  # (S,) float64 seconds after data time
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.center)
        shapes = {
            "center": (n, 3), "size": (n, 3), "yaw": (n,), "velocity": (n, 2),
            "label": (n,), "score": (n,), "attribute": (n,),
        }
        for name, shape in shapes.items():
            arr = getattr(self, name)
            if arr.shape != shape:
                raise ValueError(f"Boxes.{name} has shape {arr.shape}, expected {shape}")
        if self.traj is not None:
            if self.traj_prob is None or self.traj_times is None:
                raise ValueError("Boxes.traj needs traj_prob and traj_times")
            if self.traj.ndim != 4 or self.traj.shape[0] != n or self.traj.shape[3] != 2:
                raise ValueError(f"Boxes.traj has shape {self.traj.shape}, expected (N, M, S, 2)")
            m, s = self.traj.shape[1:3]
            if self.traj_prob.shape != (n, m) or self.traj_times.shape != (s,):
                raise ValueError("Boxes.traj_prob / traj_times do not match traj")

    def __len__(self) -> int:
        return len(self.center)

    @classmethod
    def empty(cls) -> Boxes:
        return cls(
            center=np.zeros((0, 3)), size=np.zeros((0, 3)), yaw=np.zeros(0),
            velocity=np.zeros((0, 2)), label=np.zeros(0, np.int64), score=np.zeros(0),
            attribute=np.zeros(0, np.int64),
        )

    def select(self, index: np.ndarray) -> Boxes:
        """A subset by boolean mask or integer index."""
        def pick(a):
            return None if a is None else a[index]
        return replace(
            self, center=self.center[index], size=self.size[index], yaw=self.yaw[index],
            velocity=self.velocity[index], label=self.label[index], score=self.score[index],
            attribute=self.attribute[index], traj=pick(self.traj),
            traj_prob=pick(self.traj_prob), traj_times=self.traj_times,
        )

    def class_names(self) -> list[str]:
        return [DETECTION_CLASSES[i] for i in self.label]
