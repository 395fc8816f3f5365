"""Signals to `lasp bench` / `lasp experiment`: the launcher stops its run, then exits.

The services run in their own sessions (a terminal's Ctrl-C or a `timeout` reaches
only the launcher), so the launcher must stop them itself: the first SIGTERM,
SIGINT or SIGHUP raises :class:`Interrupted` where the launcher is, its `finally`
blocks stop every service in order and write what can be written, and the command
exits with 128 + the signal number. Later signals are logged and ignored, so
they cannot break off that clean-up halfway (`timeout -k` still ends it with SIGKILL).
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Iterator

log = logging.getLogger("lasp.bench")

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


class Interrupted(BaseException):
    """The launcher was told to stop by `signum` (a BaseException like KeyboardInterrupt,
    so no `except Exception` of a point's error handling swallows it)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class _Deferred:
    depth = 0
    pending: int | None = None


_deferred = _Deferred()


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """A stop signal that arrives inside this block is raised at its end (e.g. so a
    started process is always recorded before the launcher can be interrupted)."""
    _deferred.depth += 1
    try:
        yield
    finally:
        _deferred.depth -= 1
    if not _deferred.depth and _deferred.pending is not None:
        signum, _deferred.pending = _deferred.pending, None
        raise Interrupted(signum)


@contextlib.contextmanager
def owned_signals() -> Iterator[None]:
    """Turn the first stop signal into :class:`Interrupted` (main thread only; elsewhere,
    e.g. a test running the launcher in a thread, signals are left as they are)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    seen: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        if seen:
            log.warning("%s while stopping the run: ignored", signal.Signals(signum).name)
            return
        seen.append(signum)
        log.warning("%s: stopping the run", signal.Signals(signum).name)
        if _deferred.depth:
            _deferred.pending = signum
            return
        raise Interrupted(signum)

    previous = {s: signal.signal(s, on_signal) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
