"""Which services of a run hold a liveliness token (``lasp/<run>/alive/<service>``).

Every bus with a service name declares one; a peer's link lease decides how soon a
hung process' token vanishes (:class:`~lasp.shared.bus.config.BusConfig`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh

from .. import topics as _topics
from .subscription import Subscription

log = logging.getLogger(__name__)


class AliveWatcher:
    """The run's services alive now, updated as they come and go.

    ``subscribe(on_sample)`` declares the liveliness subscription (with history: the
    tokens already there are reported at once). ``on_change(service, alive)`` is
    called from the watcher's thread.
    """

    def __init__(self, subscribe: Callable[[Callable[[zenoh.Sample], None]], Subscription],
                 on_change: Callable[[str, bool], None] | None = None) -> None:
        self._cond = threading.Condition()
        self._alive: set[str] = set()
        self._on_change = on_change
        self.events: list[tuple[int, str, bool]] = []  # (wall µs, service, alive)
        self._sub = subscribe(self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        service = _topics.leaf(str(sample.key_expr))
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            if alive:
                self._alive.add(service)
            else:
                self._alive.discard(service)
            self.events.append((time.time_ns() // 1000, service, alive))
            self._cond.notify_all()
        if self._on_change is not None:
            try:
                self._on_change(service, alive)
            except Exception:
                log.exception("alive watcher callback failed for %s", service)

    @property
    def alive(self) -> frozenset[str]:
        with self._cond:
            return frozenset(self._alive)

    def wait(self, service: str, alive: bool = True, timeout: float | None = None) -> bool:
        """Block until ``service`` is (or is no longer) alive; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: (service in self._alive) == alive, timeout)

    def close(self) -> None:
        self._sub.close()
