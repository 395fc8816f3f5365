"""Limiting a process to a CPU share, as compose's `cpus:` does, and measuring what it got.

Preferred: the kernel's CFS bandwidth control. The process makes its own cgroup
(cgroup v2 `cpu.max`, or v1 `cpu.cfs_quota_us`) with quota = share x period and
moves itself in — possible as root, or where the cgroup tree is delegated.
Fallback, stated in every report: a duty cycle — after each frame the worker
idles (compute time) x (1/share - 1), which gives the same average throughput
but not the kernel's preemption inside a frame.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

PERIOD_US = 100_000
CGROUP_ROOT = Path("/sys/fs/cgroup")


@dataclass
class Throttle:
    share: float | None  # CPUs (e.g. 0.5), None = unlimited
    mechanism: str  # "none", "cfs-v2", "cfs-v1" or "duty-cycle"
    path: Path | None = None

    def describe(self) -> str:
        return "none" if self.share is None else f"{self.mechanism}:{self.share:g}"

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


def limit_cpu(share: float | None, name: str) -> Throttle:
    """Put this process under a CPU quota of `share` CPUs, by the best mechanism available."""
    if share is None or share <= 0:
        return Throttle(None, "none")
    quota = max(1000, round(share * PERIOD_US))
    v2 = CGROUP_ROOT / "cgroup.controllers"
    attempts = []
    if v2.is_file() and "cpu" in v2.read_text().split():
        attempts.append(
            (
                "cfs-v2",
                CGROUP_ROOT / f"lasp-{name}-{os.getpid()}",
                "cpu.max",
                f"{quota} {PERIOD_US}",
            )
        )
    for v1 in (CGROUP_ROOT / "cpu", CGROUP_ROOT / "cpu,cpuacct"):
        if (v1 / "cpu.cfs_quota_us").is_file():
            attempts.append(
                ("cfs-v1", v1 / f"lasp-{name}-{os.getpid()}", "cpu.cfs_quota_us", str(quota))
            )
            break
    for mechanism, path, knob, value in attempts:
        try:
            path.mkdir(exist_ok=True)
            if mechanism == "cfs-v1":
                (path / "cpu.cfs_period_us").write_text(str(PERIOD_US))
            (path / knob).write_text(value)
            (path / "cgroup.procs").write_text(str(os.getpid()))
            log.info("CPU limited to %.2f by %s (%s)", share, mechanism, path)
            return Throttle(share, mechanism, path)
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
