"""Compensators by name, as the service's `--method` and the reports spell them."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

from .base import Compensator
from .constant_velocity import ConstantVelocityCompensator
from .kalman import KalmanCompensator
from .trajectory import TrajectoryCompensator
from .zero_hold import ZeroHoldCompensator

# In the order the report tables list them (shared/scoring/report.py): the Kalman tracker
# held at its tracks' data time (`hold`: tracking without moving the tracks to the query
# time) comes just before the tracker itself.
METHODS: dict[str, Callable[..., Compensator]] = {
    ZeroHoldCompensator.name: ZeroHoldCompensator,
    ConstantVelocityCompensator.name: ConstantVelocityCompensator,
    KalmanCompensator.held_name: partial(KalmanCompensator, hold=True),
    KalmanCompensator.name: KalmanCompensator,
    TrajectoryCompensator.name: TrajectoryCompensator,
}

# How tables name a method where its name (a key on the bus: no spaces or brackets) is not
# the name readers know it by; any other is named by its method name.
LABELS: dict[str, str] = {KalmanCompensator.held_name: "kalman (held)"}


def available_methods() -> list[str]:
    """The registered method names, in a stable order."""
    return list(METHODS)


def method_label(name: str) -> str:
    """How a table names method `name`."""
    return LABELS.get(name, name)


def make_compensator(name: str, **options) -> Compensator:
    """A fresh compensator; `options` go to its constructor (unknown ones raise TypeError)."""
    try:
        factory = METHODS[name]
    except KeyError:
        known = ", ".join(available_methods())
        raise ValueError(f"unknown compensation method {name!r} (known: {known})") from None
    return factory(**options)
