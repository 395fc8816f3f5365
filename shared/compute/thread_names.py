"""OS-level thread names, so `top -H`, `perf sched` and py-spy tell a service's threads apart
(Python 3.11's threading names stay inside Python)."""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

_PR_SET_NAME = 15
_LIMIT = 15  # the kernel keeps 15 bytes of a thread's name
_libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True) if sys.platform == "linux" \
    else None


def short_name(name: str) -> str:
    """`lasp-sub lasp/r1/detections/*` -> `sub detections`: the topic, not the run."""
    head, _, key = name.partition(" ")
    parts = [p for p in key.split("/") if p and p != "*"]
    topic = parts[2] if len(parts) > 2 else (parts[-1] if parts else "")
    short = f"{head.removeprefix('lasp-')} {topic}".strip()
    return short[:_LIMIT]


def name_os_thread(name: str, *, shorten: bool = True) -> None:
    """Give the calling thread `short_name(name)` in the kernel (Linux; elsewhere nothing).

    `shorten=False` keeps a name chosen short already (its first 15 bytes), e.g. the
    compute thread's `lasp-compute`, which the threads it creates inherit.
    """
    if _libc is None:
        return
    kernel_name = short_name(name) if shorten else name
    _libc.prctl(_PR_SET_NAME, kernel_name.encode()[:_LIMIT], 0, 0, 0)
