"""The agents of the synthetic world: their kinds and the records that describe each one.

A kind (a nuScenes detection class) fixes an agent's size and, for drivers, the
speeds it likes; :mod:`.population` spawns :class:`Mover` and :class:`Static`
records of these kinds, :mod:`.traffic` moves the movers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .paths import Path

# Mean nuScenes box sizes (w, l, h) and a relative spread per class.
CLASS_SIZE: dict[str, tuple[tuple[float, float, float], float]] = {
    "car": ((1.95, 4.6, 1.7), 0.08),
    "truck": ((2.5, 6.9, 2.9), 0.12),
    "bus": ((2.95, 11.0, 3.4), 0.05),
    "trailer": ((2.9, 10.5, 3.6), 0.1),
    "construction_vehicle": ((2.8, 6.4, 3.2), 0.1),
    "pedestrian": ((0.67, 0.73, 1.76), 0.07),
    "motorcycle": ((0.77, 2.1, 1.47), 0.06),
    "bicycle": ((0.6, 1.75, 1.3), 0.05),
    "traffic_cone": ((0.41, 0.41, 1.0), 0.08),
    "barrier": ((2.5, 0.5, 0.98), 0.05),
}
DESIRED_SPEED = {  # m/s range when driving freely
    "car": (8.0, 14.0),
    "truck": (7.0, 11.0),
    "bus": (6.0, 10.0),
    "motorcycle": (9.0, 15.0),
    "bicycle": (3.0, 6.0),
    "construction_vehicle": (2.0, 4.0),
}


@dataclass
class Mover:
    """An agent that moves: its path and its plan for the scene (lane changes, stops, moods).

    A driver (IDM), a walker, or a trailer that follows its truck's arc length.
    """

    cls: str
    size: np.ndarray
    path: Path
    s0: float
    v0: float
    v_des: float
    lateral0: float = 0.0
    lane_changes: tuple[tuple[float, float, float], ...] = ()  # (s start, delta, length)
    stops: tuple[tuple[float, float], ...] = ()  # (s, wait seconds)
    pauses: tuple[tuple[float, float], ...] = ()  # (t start, duration) for walkers
    pace: tuple[tuple[float, float], ...] = ()  # (t, factor): the driver's mood changes its speed
    driver: bool = True  # IDM driver (else a walker)
    towed_by: int = -1  # index of the truck towing this trailer
    tow_gap: float = 0.0


@dataclass
class Static:
    """An agent that stands still all scene long: parked or idle, a cone or a barrier."""

    cls: str
    size: np.ndarray
    xy: np.ndarray
    yaw: float
    attribute: int


def sample_size(rng: np.random.Generator, cls: str) -> np.ndarray:
    """A box size (w, l, h) for one agent of kind `cls`: the class mean, spread by up to 30 %."""
    mean, spread = CLASS_SIZE[cls]
    return np.asarray(mean) * np.clip(1 + rng.normal(0, spread, 3), 0.7, 1.3)
