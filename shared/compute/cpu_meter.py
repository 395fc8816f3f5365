"""Measuring the CPU a throttled worker got: CPU time over wall time, per thread or per process.

The throttle (:mod:`lasp.shared.compute.throttle`) sets a share; what a run reports is
measured here, so a report states the share the work actually received (a
throttle that failed to bite shows as a share above the one asked for).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

_TASKS = Path("/proc/self/task")


def thread_cpu_ns(tid: int) -> int | None:
    """CPU time in ns of thread `tid` of this process, None if it is gone (or unreadable)."""
    task = _TASKS / str(tid)
    try:
        return int((task / "schedstat").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        pass
    try:  # utime + stime in clock ticks, after the parenthesised name
        fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) * 1_000_000_000 // os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


class ThreadsCpuClock:
    """CPU seconds of a set of threads that changes over time (threads come and go).

    A thread that exited keeps counting as last seen; a TID the kernel reuses for a
    new thread (its CPU time going backwards) retires the old thread's time first.
    """

    def __init__(self) -> None:
        self._seen: dict[int, int] = {}
        self._retired_ns = 0

    def seconds(self, tids: Iterable[int]) -> float:
        """The CPU seconds of every thread ever passed in, `tids` read now."""
        for tid in tids:
            ns = thread_cpu_ns(tid)
            if ns is None:
                continue
            prev = self._seen.get(tid)
            if prev is not None and ns < prev:  # a TID reused by a new thread
                self._retired_ns += prev
            self._seen[tid] = ns
        return (self._retired_ns + sum(self._seen.values())) / 1e9


class ShareMeter:
    """CPU time over wall time during the measured sections.

    `cpu_time` is the clock of what is throttled (default the whole process;
    :meth:`Throttle.cpu_time` for per-thread quotas, the child's for a compute
    process); `process_time` the clock of everything (`process_share`: the
    throttled threads plus the harness's).
    """

    def __init__(self, cpu_time: Callable[[], float] = time.process_time,
                 process_time: Callable[[], float] = time.process_time) -> None:
        self._clock = cpu_time
        self._process_clock = process_time
        self.cpu = 0.0
        self.process_cpu = 0.0
        self.wall = 0.0

    @contextlib.contextmanager
    def measure(self) -> Iterator[None]:
        c0, p0, w0 = self._clock(), self._process_clock(), time.perf_counter()
        yield
        self.cpu += self._clock() - c0
        self.process_cpu += self._process_clock() - p0
        self.wall += time.perf_counter() - w0

    @property
    def share(self) -> float | None:
        return self.cpu / self.wall if self.wall > 0 else None

    @property
    def process_share(self) -> float | None:
        return self.process_cpu / self.wall if self.wall > 0 else None
