"""What a CPU share means to the kernel's CFS bandwidth control: a period and a quota.

Pure arithmetic, no cgroup touched: :mod:`lasp.shared.compute.throttle` applies these
numbers to this process, and compose (lasp/launch/compose.py) writes the same ones
into a container's `cpu_period`/`cpu_quota`, so a container and a local run get
the same throttle. The period is short (default 10 ms, not the kernel's 100 ms), so
a spent quota holds the throttled threads back for milliseconds, not tens of them.
"""

from __future__ import annotations

import math

DEFAULT_PERIOD_US = 10_000
MIN_PERIOD_US = 1_000  # the kernel's bounds on cpu.cfs_period_us / cpu.max
MAX_PERIOD_US = 1_000_000
MIN_QUOTA_US = 1_000


def check_period(period_us: object) -> int:
    """A CFS period in µs the kernel accepts (1 ms .. 1 s), or a ValueError saying why not."""
    try:
        value = float(str(period_us).strip())
    except ValueError:
        raise ValueError(f"CFS period {period_us!r} is not a number of microseconds") from None
    if not math.isfinite(value) or not value.is_integer():
        raise ValueError(f"CFS period {period_us!r} is not a whole number of microseconds")
    if not MIN_PERIOD_US <= value <= MAX_PERIOD_US:
        raise ValueError(
            f"CFS period {period_us!r} us is outside the kernel's "
            f"{MIN_PERIOD_US}..{MAX_PERIOD_US} us (1 ms .. 1 s); default {DEFAULT_PERIOD_US}"
        )
    return int(value)


def default_threads(share: float | None) -> int | None:
    """Compute threads for a CPU share: ceil(share), at least 1; None when unlimited."""
    if share is None or share <= 0:
        return None
    return max(1, math.ceil(round(share, 6)))


def cfs_budget(share: float | None, period_us: object = DEFAULT_PERIOD_US
               ) -> tuple[int, int] | None:
    """(period, quota) in µs for `share` CPUs, None when unlimited (share None or <= 0).

    The period is `period_us` (checked by :func:`check_period`) unless the share's
    quota would be under the kernel's 1 ms minimum: then the shortest period that
    allows it. The same numbers go into compose's `cpu_period`/`cpu_quota`
    (lasp/launch/compose.py), so a container and a local run get the same throttle.
    """
    period = check_period(period_us)
    if share is None or share <= 0:
        return None
    if share * period < MIN_QUOTA_US:
        period = min(MAX_PERIOD_US, math.ceil(MIN_QUOTA_US / share))
    return period, max(MIN_QUOTA_US, round(share * period))
