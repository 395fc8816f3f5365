"""The one hand-off from receiving threads to a consumer: :class:`Inbox`.

A subscription's inbox (``Bus.subscribe``) and a node's event loop (``Node.events``)
both take their messages from one. Hand-off: a deque under a plain lock plus a
second lock used as a binary "something may be waiting" signal (released by the
producer, acquired by ``recv``). Both are C-level locks, so the wake-up runs no
Python code of ``threading.Condition``: on a loaded 2-vCPU host that code, run with
cold caches after every wait, was most of the hand-off's cost.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

from .errors import BusClosed

M = TypeVar("M")
SIGNAL_POLL_S = 0.25  # a blocking recv wakes this often, so Ctrl-C reaches the main thread


class Inbox(Generic[M]):
    """Items waiting to be taken: in order, except latest-wins slots, which keep only
    their newest item and are taken when no ordered item waits.

    ``recv`` blocks (interruptibly) up to ``timeout`` seconds and returns None on
    timeout; once the inbox has ended (:meth:`end`, :meth:`close`) and is drained it
    raises :class:`BusClosed`. Iterating yields items until then. Reliable items are
    unbounded: memory grows behind a stalled consumer rather than anything being lost.
    """

    def __init__(self, name: str = "inbox") -> None:
        self.name = name
        self.overwritten: dict[str, int] = {}  # per slot: items replaced before being taken
        self._items: deque[M] = deque()
        self._latest: dict[str, M] = {}
        self._lock = threading.Lock()  # guards _items and _latest
        self._ready = threading.Lock()  # held = "nothing new"; released by the producer
        self._ready.acquire()
        self._ended = False
        self._closers: list[Callable[[], None]] = []

    def _signal(self) -> None:
        try:  # noqa: SIM105 (contextlib.suppress is Python code; this is the hot path)
            self._ready.release()
        except RuntimeError:  # already signalled
            pass

    def put(self, item: M, slot: str | None = None) -> None:
        """Queue ``item``; with a ``slot``, replace the item of that slot still waiting."""
        with self._lock:
            if slot is None:
                self._items.append(item)
            else:
                if slot in self._latest:
                    self.overwritten[slot] = self.overwritten.get(slot, 0) + 1
                self._latest[slot] = item
        self._signal()

    def wake(self) -> None:
        """Wake a waiting ``recv`` with nothing to take (its caller has more to check)."""
        self._signal()

    def recv(self, timeout: float | None = None) -> M | None:
        deadline = None
        while True:
            with self._lock:
                if self._items or self._latest:
                    if self._items:
                        item = self._items.popleft()
                    else:
                        item = self._latest.pop(next(iter(self._latest)))
                    if self._items or self._latest:
                        self._signal()  # more left: leave the signal up for the next taker
                    return item
            if self._ended:
                self._signal()  # wake any other waiter too
                raise BusClosed(f"{self.name} is closed")
            if timeout is None:
                # in slices: a process-directed SIGINT may land on another thread, and the
                # main thread runs Python's handler only once it wakes (seen: a 15 s hang)
                self._ready.acquire(timeout=SIGNAL_POLL_S)
                continue
            if deadline is None:
                deadline = time.monotonic() + timeout
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self._ready.acquire(timeout=remaining)

    def end(self) -> None:
        """No more items will come (the source is gone); what waits can still be taken."""
        self._ended = True
        self._signal()

    def on_close(self, fn: Callable[[], None]) -> None:
        """Also call ``fn`` (e.g. undeclare the feeding subscription) on :meth:`close`."""
        self._closers.append(fn)

    def close(self) -> None:
        """End the inbox and close what feeds it (idempotent; wakes a blocked ``recv``)."""
        self.end()
        closers, self._closers = self._closers, []
        for fn in closers:
            fn()

    def __len__(self) -> int:
        return len(self._items) + len(self._latest)

    def __iter__(self) -> Iterator[M]:
        while True:
            try:
                msg = self.recv()
            except BusClosed:
                return
            if msg is not None:
                yield msg
