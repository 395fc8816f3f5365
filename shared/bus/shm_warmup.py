"""Warm Zenoh's shared-memory path between every pair of a run's processes before it plays.

Measured here (bench/bench_shm_first.py; docs/transport.md, the bus contract): the first two large
messages one process sends another on this host arrive ~15-24 ms and ~4 ms late
(shared memory off: ~1 ms) whatever their key, then ~1 ms: the receiver's first
use of that sender's shared memory. In a run that is the first answers of every
compensator and the first detections, late at the start of every run. Three 4 KB
payloads (over Zenoh's 3 KB shared-memory threshold) on a key of their own,
`lasp/<run>/warmup/<service>`, take that cost before the run: each bus sends them
for every service's liveliness token it sees (those there when it opens, its own
included, and each newcomer's), and receives everyone's into a ring of one that
nobody reads (no Python runs for them). The receiving subscription is declared
before the bus's own token, so a peer that sees the token and sends reaches it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
from typing import Any

import zenoh

from .pump import pump_thread

log = logging.getLogger("lasp.shared.bus.shm_warmup")

WARMUP_PUTS = 3
WARMUP_BYTES = 4096  # over the 3 KB transport_optimization threshold: goes through shm
CLOSE_TIMEOUT_S = 2.0


class ShmWarmup:
    """The warm-up traffic of one bus: a sink for everyone's, a sender of its own."""

    def __init__(self, session: zenoh.Session, all_key: str) -> None:
        # a ring of one that is never read: the samples are resolved by Zenoh's threads,
        # which is the warm-up, and dropped there
        self._sink = session.declare_subscriber(all_key, zenoh.handlers.RingChannel(1))
        self._session = session
        self._pub: Any = None
        self._watch: Any = None
        self._thread: threading.Thread | None = None
        self.bursts = 0

    def start(self, own_key: str, alive_key: str) -> None:
        """Send a burst for every service's token, those already there included (after
        this bus's own token): a burst sent at once may precede the session's knowledge
        of the subscribers already there, and reach nobody."""
        self._pub = self._session.declare_publisher(
            own_key, congestion_control=zenoh.CongestionControl.BLOCK, express=True,
            priority=zenoh.Priority.BACKGROUND)
        self._watch = self._session.liveliness().declare_subscriber(
            alive_key, zenoh.handlers.FifoChannel(256), history=True)
        self._thread = pump_thread(self._watch.handler, self._on_token, lambda: None,
                                   "lasp-warmup")

    def _on_token(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.burst()

    def burst(self) -> None:
        """WARMUP_PUTS payloads of WARMUP_BYTES: never raises (a warm-up is best effort)."""
        try:
            for _ in range(WARMUP_PUTS):
                self._pub.put(os.urandom(WARMUP_BYTES))
            self.bursts += 1
        except (zenoh.ZError, RuntimeError) as exc:  # the session is closing
            log.debug("shared-memory warm-up not sent: %s", exc)

    def close(self) -> None:
        """The watch first, and its thread out of any burst, before the publisher goes."""
        for handle in (self._watch, self._sink):
            if handle is not None:
                with contextlib.suppress(zenoh.ZError):  # undeclared with the session
                    handle.undeclare()
        if self._thread is not None:
            self._thread.join(CLOSE_TIMEOUT_S)
        if self._pub is not None and (self._thread is None or not self._thread.is_alive()):
            with contextlib.suppress(zenoh.ZError):
                self._pub.undeclare()
