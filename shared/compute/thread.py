"""The one thread that runs a plugin's work, so that a per-thread CPU quota covers all of it.

Per-thread throttling (:func:`lasp.shared.compute.throttle.limit_cpu` with
``per_thread=True``) puts only the threads that enter the quota cgroup under it.
This thread enters by its own TID before it runs anything, so every thread it
creates afterwards — torch's OpenMP pool, which libgomp creates on the first
parallel region of the thread that opens it — is created inside and inherits the
quota, while the receiving threads stay outside.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

from .thread_names import name_os_thread
from .throttle import Throttle

T = TypeVar("T")


class ComputeThread:
    """The one thread that runs a plugin's work, inside the throttle's quota when per thread.

    Its thread is started on the first :meth:`call` and enters the quota cgroup
    (its own TID) before anything else, so the threads it creates afterwards —
    torch's intra-op (OpenMP) pool above all — are created inside. Run all torch
    work through :meth:`call`, constructing the plugin included: a pool made by
    another thread (e.g. the main thread loading a model) is that thread's and
    stays where it is. The OS thread is named `name` (its pool inherits the name).
    With a whole-process quota or no throttle it is simply a worker thread.
    """

    def __init__(self, throttle: Throttle, name: str = "lasp-compute") -> None:
        self.throttle = throttle
        self.name = name
        self.tid: int | None = None
        self._refused: OSError | None = None
        self._pool = ThreadPoolExecutor(1, thread_name_prefix=name, initializer=self._start)

    def _start(self) -> None:
        name_os_thread(self.name, shorten=False)
        self.tid = threading.get_native_id()
        try:
            self.throttle.enter()
        except OSError as exc:  # every call raises it: nothing runs outside the quota
            self._refused = exc

    def _run(self, fn: Callable[..., T], args: tuple, kwargs: dict) -> T:
        if self._refused is not None:
            raise OSError(f"the compute thread cannot enter the CPU quota: {self._refused}")
        return fn(*args, **kwargs)

    def call(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """`fn(*args, **kwargs)` on the compute thread; its result, or its exception raised here."""
        return self._pool.submit(self._run, fn, args, kwargs).result()

    def close(self) -> None:
        self._pool.shutdown(wait=True)

    def __enter__(self) -> ComputeThread:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
