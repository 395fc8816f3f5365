"""Compute in a child process under its own CPU quota, so a spent quota never stalls the receiver.

A per-thread quota keeps the receiving threads out of the cgroup, but not out of
CPython's GIL: a compute thread throttled while it holds the GIL stalls every
Python thread of its process (the bus callbacks included) until its quota
refills, up to period x (1 - share) — 7.5 ms at a quarter CPU with a 10 ms period
(measured in bench/bench_throttle.py). A child process has a GIL of its own. It
puts itself, whole, under the quota (`limit_cpu(..., per_thread=False)`: its
torch pool, its Python, everything), builds its state there with the quota
lifted (start-up is not what is measured), and then serves calls from the
parent over a pipe: `call(fn, *args)` runs `fn(state, *args)` in the child and
returns its result (or raises its exception here). The parent — receiving,
encoding, publishing — is outside the quota and keeps its own GIL.

Functions and arguments cross by pickle: `fn` must be a module-level function,
its arguments and result plain data (a frame's JPEGs and matrices: ~0.1 ms).
A child that dies (a crash, the OOM killer) raises :class:`ComputeProcessDied`
in the parent on the next call, never a hang; `close()` stops it, killing it if
it does not stop in time.
"""

from __future__ import annotations

import contextlib
import logging
import math
import multiprocessing
import os
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")
START_TIMEOUT_S = 120.0  # building a plugin loads torch and a checkpoint
STOP_TIMEOUT_S = 5.0
POLL_S = 0.5


class ComputeProcessDied(RuntimeError):
    """The compute child exited (or its pipe broke) while the parent still needed it."""


class ComputeProcessError(RuntimeError):
    """An exception raised in the child that could not be sent back as itself."""


@dataclass(frozen=True)
class ChildInfo:
    """What the child says once built: its throttle and the state's own description."""

    pid: int
    throttle: str  # e.g. "cfs-v1:0.5 period 10 ms", "none"
    mechanism: str
    info: Any  # what the factory's `describe(state)` returned
    cpus: tuple[int, ...] = ()  # the CPUs it runs on


def compute_cpus(share: float | None, available: set[int] | None = None) -> set[int] | None:
    """The CPUs a compute child of `share` CPUs is kept on: the last ceil(share) of ours.

    The receiving process keeps the others (:func:`keep_off`). Measured
    (bench/bench_throttle.py, ticks every 2 ms): a receiver free to run anywhere is
    often woken on the CPU the throttled child has just left idle, and when the
    child's quota refills the child takes that CPU back and the receiver waits out
    its slice: receive p99 3.7-4 ms at a quarter or half CPU; with the two on CPUs
    of their own, 0.6-0.7 ms. A share s can use at most ceil(s) CPUs at once, so
    keeping it on ceil(s) of them costs it nothing. None (no pinning) when
    unlimited or when the share needs every CPU we have.
    """
    cpus = sorted(available if available is not None else os.sched_getaffinity(0))
    if share is None or share <= 0:
        return None
    need = max(1, math.ceil(round(share, 6)))
    if need >= len(cpus):
        return None
    return set(cpus[-need:])


def keep_off(cpus: set[int] | None) -> set[int] | None:
    """Move the calling thread (and the threads it makes later) off `cpus`; returns
    the CPUs it is left on (None: nothing to do, or refused)."""
    if not cpus:
        return None
    rest = set(os.sched_getaffinity(0)) - set(cpus)
    if not rest:
        return None
    try:
        os.sched_setaffinity(0, rest)
    except OSError:
        return None
    return rest


def _serve(conn: Connection, share: float | None, name: str, period_us: int,
           factory: Callable[..., Any], args: tuple, describe: Callable[[Any], Any] | None,
           nice: int | None, cpus: set[int] | None) -> None:
    """The child: quota, state, then calls until told to stop (or the parent is gone)."""
    from .throttle import limit_cpu

    throttle = None
    if nice is not None:  # not the parent's: a receiver may run at a higher priority
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, nice)
    if cpus:  # before torch makes its pool: the threads inherit it
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, cpus)
    try:
        throttle = limit_cpu(share, name, period_us, per_thread=False)
        with throttle.lifted():
            state = factory(*args)
        info = describe(state) if describe is not None else None
        conn.send(("ready", ChildInfo(multiprocessing.current_process().pid or 0,
                                      throttle.describe(), throttle.mechanism, info,
                                      tuple(sorted(os.sched_getaffinity(0))))))
    except BaseException as exc:
        _send_error(conn, exc)
        if throttle is not None:
            throttle.release()
        return
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):  # the parent is gone
                return
            if msg[0] == "stop":
                return
            _, fn, call_args = msg
            t0 = time.perf_counter()
            try:
                result = fn(state, *call_args)
                throttle.after_compute(time.perf_counter() - t0)  # the duty-cycle fallback
                conn.send(("ok", result, time.process_time()))
            except Exception as exc:
                _send_error(conn, exc)
    finally:
        throttle.release()


def _send_error(conn: Connection, exc: BaseException) -> None:
    text = "".join(traceback.format_exception(exc))
    try:
        conn.send(("error", exc, text))
    except Exception:
        with contextlib.suppress(OSError):
            conn.send(("error", ComputeProcessError(f"{type(exc).__name__}: {exc}"), text))


class ComputeProcess:
    """`factory(*args)` built and served in a child under a quota of `share` CPUs."""

    def __init__(self, factory: Callable[..., Any], args: tuple = (), *, share: float | None,
                 name: str, period_us: int, describe: Callable[[Any], Any] | None = None,
                 start_timeout_s: float = START_TIMEOUT_S, nice: int | None = 0,
                 cpus: set[int] | None = None) -> None:
        ctx = multiprocessing.get_context("spawn")  # no inherited threads or bus sessions
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, name=f"{name}-compute", daemon=True,
                                 args=(child, share, name, period_us, factory, args, describe,
                                       nice, cpus))
        self._proc.start()
        child.close()
        self._cpu_s = 0.0
        self._closed = False
        try:
            reply = self._receive(start_timeout_s, "start")
        except BaseException:
            self.close()
            raise
        self.info: ChildInfo = reply[1]

    @property
    def pid(self) -> int:
        return self.info.pid

    def cpu_time(self) -> float:
        """The child's CPU seconds (all its threads) as of the last call's return."""
        return self._cpu_s

    def call(self, fn: Callable[..., T], *args: Any, timeout_s: float | None = None) -> T:
        """`fn(state, *args)` in the child; its result, or its exception raised here."""
        if self._closed:
            raise ComputeProcessDied("the compute process is closed")
        try:
            self._conn.send(("call", fn, args))
        except (BrokenPipeError, OSError) as exc:
            raise self._died(f"send failed: {exc}") from None
        reply = self._receive(timeout_s, getattr(fn, "__name__", "call"))
        self._cpu_s = reply[2]
        return reply[1]

    def _receive(self, timeout_s: float | None, what: str) -> tuple:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            wait = POLL_S if deadline is None else min(POLL_S, deadline - time.monotonic())
            if wait <= 0:
                raise TimeoutError(f"compute process: no answer to {what} in {timeout_s:g} s")
            try:
                if self._conn.poll(wait):
                    reply = self._conn.recv()
                    break
            except (EOFError, OSError):
                raise self._died(f"pipe closed during {what}") from None
            if not self._proc.is_alive():
                raise self._died(f"exited during {what}")
        if reply[0] == "error":
            exc: BaseException = reply[1]
            log.debug("compute process raised:\n%s", reply[2])
            raise exc
        return reply

    def _died(self, why: str) -> ComputeProcessDied:
        self._proc.join(0.5)
        code = self._proc.exitcode
        return ComputeProcessDied(f"the compute process {why} (exit code {code})")

    def close(self) -> None:
        """Stop the child: ask, then terminate, then kill; idempotent."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(OSError):
            self._conn.send(("stop",))
        self._proc.join(STOP_TIMEOUT_S)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(STOP_TIMEOUT_S)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(STOP_TIMEOUT_S)
        self._conn.close()

    def __enter__(self) -> ComputeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
