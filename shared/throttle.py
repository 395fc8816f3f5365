"""Limiting a process to a CPU share, as compose's `cpus:` does, and measuring what it got.

Preferred: the kernel's CFS bandwidth control. The process makes its own cgroup
(cgroup v2 `cpu.max`, or v1 `cpu.cfs_period_us` + `cpu.cfs_quota_us`) with
quota = share x period and moves itself in — possible as root, or where the
cgroup tree is delegated. The period is short (default 10 ms, not the kernel's
100 ms): a process that has spent its quota is frozen — every thread, its
receiving thread included — until the period ends, so at share s a quota
burnt by s-many busy threads holds the process for at most
period x (1 - s / threads), e.g. 5 ms at 1 CPU on two threads with a 10 ms
period, against 50 ms with 100 ms. Run about ceil(s) compute threads (the
detector worker does) and the freeze is short. The kernel takes periods of
1 ms .. 1 s and quotas of at least 1 ms; a share too small for its period's
1 ms quota gets a longer period (stated in `describe()`).
Fallback, stated in every report: a duty cycle — after each frame the worker
idles (compute time) x (1/share - 1), which gives the same average throughput
but not the kernel's preemption inside a frame.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

DEFAULT_PERIOD_US = 10_000
MIN_PERIOD_US = 1_000  # the kernel's bounds on cpu.cfs_period_us / cpu.max
MAX_PERIOD_US = 1_000_000
MIN_QUOTA_US = 1_000
CGROUP_ROOT = Path("/sys/fs/cgroup")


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


@dataclass
class Throttle:
    share: float | None  # CPUs (e.g. 0.5), None = unlimited
    mechanism: str  # "none", "cfs-v2", "cfs-v1" or "duty-cycle"
    path: Path | None = None
    period_us: int | None = None  # the CFS period (kernel mechanisms only)

    def describe(self) -> str:
        """E.g. `cfs-v1:1 period 10 ms`, `duty-cycle:0.5` or `none`."""
        if self.share is None:
            return "none"
        if self.period_us is None:
            return f"{self.mechanism}:{self.share:g}"
        return f"{self.mechanism}:{self.share:g} period {self.period_us / 1000:g} ms"

    def after_compute(self, compute_s: float) -> float:
        """The duty-cycle fallback's idle time after a frame (0 for the kernel mechanisms)."""
        if self.mechanism != "duty-cycle" or not self.share or self.share >= 1:
            return 0.0
        idle = compute_s * (1.0 / self.share - 1.0)
        time.sleep(idle)
        return idle

    def release(self) -> None:
        """Move back to the parent cgroup and remove ours."""
        if self.path is None:
            return
        with contextlib.suppress(OSError):
            (self.path.parent / "cgroup.procs").write_text(str(os.getpid()))
            self.path.rmdir()
        self.path = None


def limit_cpu(share: float | None, name: str, period_us: int = DEFAULT_PERIOD_US) -> Throttle:
    """Put this process under a CPU quota of `share` CPUs, by the best mechanism available.

    `period_us` is the CFS period (checked by :func:`check_period`); a share whose
    quota would be under the kernel's 1 ms minimum gets the shortest period that
    allows it.
    """
    period_us = check_period(period_us)
    if share is None or share <= 0:
        return Throttle(None, "none")
    if share * period_us < MIN_QUOTA_US:
        longer = min(MAX_PERIOD_US, math.ceil(MIN_QUOTA_US / share))
        log.info(
            "CPU share %g needs a %d us period for a 1 ms quota (asked %d us)",
            share,
            longer,
            period_us,
        )
        period_us = longer
    quota = max(MIN_QUOTA_US, round(share * period_us))
    v2 = CGROUP_ROOT / "cgroup.controllers"
    attempts = []
    if v2.is_file() and "cpu" in v2.read_text().split():
        attempts.append(
            (
                "cfs-v2",
                CGROUP_ROOT / f"lasp-{name}-{os.getpid()}",
                [("cpu.max", f"{quota} {period_us}")],
            )
        )
    for v1 in (CGROUP_ROOT / "cpu", CGROUP_ROOT / "cpu,cpuacct"):
        if (v1 / "cpu.cfs_quota_us").is_file():
            # the period first: a new cgroup's quota is -1, so any period is accepted
            attempts.append(
                (
                    "cfs-v1",
                    v1 / f"lasp-{name}-{os.getpid()}",
                    [("cpu.cfs_period_us", str(period_us)), ("cpu.cfs_quota_us", str(quota))],
                )
            )
            break
    for mechanism, path, knobs in attempts:
        try:
            path.mkdir(exist_ok=True)
            for knob, value in knobs:
                (path / knob).write_text(value)
            (path / "cgroup.procs").write_text(str(os.getpid()))
            log.info(
                "CPU limited to %.2f by %s, period %d us (%s)", share, mechanism, period_us, path
            )
            return Throttle(share, mechanism, path, period_us)
        except OSError as exc:
            log.info("%s throttle not possible here (%s)", mechanism, exc)
            with contextlib.suppress(OSError):
                path.rmdir()
    log.warning("no CFS quota available: CPU share %.2f emulated by a duty cycle", share)
    return Throttle(share, "duty-cycle")


class ShareMeter:
    """CPU time over wall time of this process during the measured sections."""

    def __init__(self) -> None:
        self.cpu = 0.0
        self.wall = 0.0

    @contextlib.contextmanager
    def measure(self):
        c0, w0 = time.process_time(), time.perf_counter()
        yield
        self.cpu += time.process_time() - c0
        self.wall += time.perf_counter() - w0

    @property
    def share(self) -> float | None:
        return self.cpu / self.wall if self.wall > 0 else None
