"""Range checks of the values a run is configured with, one function per value.

Each takes the value as given (a string from a command line or a variable) and
returns it parsed, or raises ValueError saying why not, in one line. The CLI uses
them as argparse types (lasp/arguments.py), so a bad value is refused where it is
parsed, before anything starts; the launcher's pre-flight
(lasp/experiment/preflight.py) applies the same functions to the values a topology
hands its services, so a compose file, an `--env` or a grid cannot slip past them.
"""

from __future__ import annotations

import math

from .profiles import NO_PROFILE, ProfileError, load_profile

MAX_RATE = 10.0  # playback faster than this is no streaming benchmark (and no host keeps up)
UNLIMITED = "unlimited"  # the CPU share word for no limit (0 means the same)


def _number(v: str | float, what: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {v!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{what} must be finite, got {v!r}")
    return x


def cpu_share(v: str | float) -> float:
    """A CPU share (cores, e.g. 0.5); `unlimited` or 0 for no limit (returned as 0)."""
    if isinstance(v, str) and v.strip().lower() == UNLIMITED:
        return 0.0
    x = _number(v, "the CPU share")
    if x < 0:
        raise ValueError(
            f"the CPU share must be > 0 (cores), or {UNLIMITED} / 0 for no limit, got {v!r}")
    return x


def playback_rate(v: str | float) -> float:
    """A playback speed: 0 < rate <= MAX_RATE (1 = real time)."""
    x = _number(v, "the playback rate")
    if not 0 < x <= MAX_RATE:
        raise ValueError(
            f"the playback rate must be > 0 and <= {MAX_RATE:g} (1 = real time), got {v!r}")
    return x


def grace_ms(v: str | float) -> float:
    """A scoring grace in milliseconds, >= 0."""
    x = _number(v, "the grace")
    if x < 0:
        raise ValueError(f"the grace must be >= 0 ms, got {v!r}")
    return x


def seconds(v: str | float) -> float:
    """A duration in seconds, > 0."""
    x = _number(v, "the duration")
    if x <= 0:
        raise ValueError(f"the duration must be > 0 s, got {v!r}")
    return x


def wait_seconds(v: str | float) -> float:
    """A time to wait in seconds, >= 0 (0: not at all)."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        x = -1.0
    if not x >= 0:
        raise ValueError(f"must be a number of seconds >= 0, got {v!r}")
    return x


def thread_count(v: str | int) -> int:
    """A number of compute threads, >= 1."""
    try:
        n = int(v)
    except (TypeError, ValueError):
        n = 0
    if n < 1:
        raise ValueError(f"threads must be a whole number >= 1, got {v!r}")
    return n


def latency_profile(v: str) -> str:
    """A latency profile that loads (a name in deploy/profiles or a file), or `none`."""
    if v.strip().lower() in NO_PROFILE:
        return v
    try:
        load_profile(v)
    except ProfileError as exc:
        raise ValueError(str(exc)) from None
    return v
