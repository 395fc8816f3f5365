"""Compensators by name, as the service's `--method` and the reports spell them."""

from __future__ import annotations

from collections.abc import Callable

from .base import Compensator
from .constant_velocity import ConstantVelocityCompensator
from .kalman import KalmanCompensator
from .trajectory import TrajectoryCompensator
from .zero_hold import ZeroHoldCompensator

METHODS: dict[str, Callable[..., Compensator]] = {
    ZeroHoldCompensator.name: ZeroHoldCompensator,
    ConstantVelocityCompensator.name: ConstantVelocityCompensator,
    KalmanCompensator.name: KalmanCompensator,
    TrajectoryCompensator.name: TrajectoryCompensator,
}


def available_methods() -> list[str]:
    """The registered method names, in a stable order."""
    return list(METHODS)


def make_compensator(name: str, **options) -> Compensator:
    """A fresh compensator; `options` go to its constructor (unknown ones raise TypeError)."""
    try:
        factory = METHODS[name]
    except KeyError:
        known = ", ".join(available_methods())
        raise ValueError(f"unknown compensation method {name!r} (known: {known})") from None
    return factory(**options)
