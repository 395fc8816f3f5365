"""A declared Zenoh subscriber drained by a daemon pump thread.

Why a pump and not ``handler.recv()`` in the caller: it can neither time out nor be
interrupted by Ctrl-C. Why not Zenoh's Python callbacks: they run on a non-daemon
thread that keeps a process alive if its session is never closed; the direct ones
(``Callback(indirect=False)``, on Zenoh's network thread) were measured no faster
for a 92 kB frame and would stall the link on the GIL (shared/bus/pump.py).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

import zenoh

from .errors import BusError
from .pump import pump_thread


def _nothing() -> None:
    pass


class Subscription:
    """A live subscription feeding ``on_item`` on its pump thread; :meth:`close` undeclares it.

    ``on_end`` runs on the pump thread once the channel closes (undeclared, or the
    session closed); ``on_close`` when :meth:`close` is called (the bus forgets it).
    """

    def __init__(self, session: zenoh.Session, key: str, handler: Any,
                 on_item: Callable[[Any], None], *, liveliness: bool = False,
                 history: bool = False, on_end: Callable[[], None] | None = None,
                 on_close: Callable[[Subscription], None] | None = None) -> None:
        self.key = key
        self._on_end = on_end or _nothing
        self._on_close = on_close
        try:
            if liveliness:
                self._sub = session.liveliness().declare_subscriber(key, handler, history=history)
            else:
                self._sub = session.declare_subscriber(key, handler)
        except zenoh.ZError as exc:
            raise BusError(f"cannot subscribe to {key}: {exc}") from None
        self.thread = pump_thread(self._sub.handler, on_item, self._on_end, f"lasp-sub {key}")

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):  # already undeclared with the session
            self._sub.undeclare()
        if self._on_close is not None:
            self._on_close(self)
