"""One service's Zenoh session: :class:`Bus` (publishers, inboxes, liveliness, metrics).

* **Liveliness**: a bus with a service name holds the token
  ``lasp/<run>/alive/<service>`` while it is open.
* **Shared-memory warm-up**: such a bus also sends a few small payloads to every
  other for each liveliness token it sees, so the first real messages between two
  processes do not pay Zenoh's shared-memory set-up (shared/bus/shm_warmup.py).
* **Closing**: :meth:`Bus.close` (or the ``with`` block) undeclares everything and
  closes the session; blocked ``recv`` calls raise :class:`BusClosed`.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
import weakref
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh

from .. import topics as _topics
from ..messages import Message
from ..telemetry import Telemetry
from ..topics import Topics
from .alive import AliveWatcher
from .config import BusConfig
from .decoder import Decoder
from .errors import BusError
from .inbox import Inbox
from .qos import KIND_OF, QOS, channel
from .sender import Sender
from .shm_warmup import ShmWarmup
from .subscription import Subscription

log = logging.getLogger(__name__)

M = TypeVar("M")
PUMP_JOIN_S = 0.5  # per pump thread, once its session is closed


def _close_session(session: zenoh.Session, pumps: list[threading.Thread]) -> None:
    """Close the session, then let its pump threads return.

    At interpreter exit a daemon pump still waking up from Zenoh when finalisation
    starts is ended by pthread_exit, whose unwinding through Zenoh's native frames
    aborts the process ("FATAL: exception not rethrown"); joining them first avoids it.
    """
    try:
        if not session.is_closed():
            session.close()
    except zenoh.ZError:
        pass
    me = threading.current_thread()
    for t in list(pumps):
        if t is not me:
            t.join(PUMP_JOIN_S)


class Bus:
    """One service's Zenoh session: publishers, validated inboxes, liveliness, metrics.

    ``service`` (optional) declares the liveliness token ``lasp/<run>/alive/<service>``.
    ``telemetry`` receives the bus counters (``lasp_messages_{received,malformed,sent}_total``
    and ``lasp_callback_errors_total``, labelled by topic); without one the bus keeps
    a private registry. Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, config: BusConfig, run: str, service: str | None = None, *,
                 telemetry: Telemetry | None = None) -> None:
        self.config = config
        self.topics = Topics(run)
        self.run = run
        self.service = None if service is None else _topics.check_name(service, "service")
        self.telemetry = telemetry or Telemetry(self.service or "bus")
        tm = self.telemetry
        self._received = tm.counter("lasp_messages_received_total", "Samples received", ["topic"])
        self._malformed = tm.counter(
            "lasp_messages_malformed_total", "Received samples dropped as malformed", ["topic"])
        self._sent = tm.counter("lasp_messages_sent_total", "Messages published", ["topic"])
        self._cb_errors = tm.counter(
            "lasp_callback_errors_total", "Exceptions raised by message callbacks", ["topic"])
        self._lock = threading.Lock()
        self._subs: list[Subscription] = []
        self._senders: dict[str, Sender] = {}
        try:
            self.session = zenoh.open(config.to_zenoh())
        except zenoh.ZError as exc:
            raise BusError(f"cannot open a zenoh session ({config}): {exc}") from None
        # Close the session at interpreter exit even if the owner forgot to.
        self._pumps: list[threading.Thread] = []  # every subscription's pump thread
        self._finalizer = weakref.finalize(self, _close_session, self.session, self._pumps)
        self._token = None
        self._warmup: ShmWarmup | None = None
        if self.service is not None:
            try:
                if config.shared_memory:  # its sink before the token (shared/bus/shm_warmup.py)
                    self._warmup = ShmWarmup(self.session, self.topics.warmup())
                self._token = self.session.liveliness().declare_token(
                    self.topics.alive(self.service))
                if self._warmup is not None:
                    self._warmup.start(self.topics.warmup(self.service), self.topics.alive())
            except zenoh.ZError as exc:
                self._finalizer()
                raise BusError(f"cannot declare liveliness for {self.service}: {exc}") from None

    @property
    def warmup_bursts(self) -> int:
        """Shared-memory warm-up bursts sent so far (0 without shared memory or a service)."""
        return self._warmup.bursts if self._warmup is not None else 0

    # -- bookkeeping
    def _subscription(self, key: str, handler: Any, on_item: Callable[[Any], None],
                      **kw: Any) -> Subscription:
        sub = Subscription(self.session, key, handler, on_item, on_close=self._forget, **kw)
        with self._lock:
            self._subs.append(sub)
            self._pumps[:] = [t for t in self._pumps if t.is_alive()]
            self._pumps.append(sub.thread)
        return sub

    def _forget(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    def _receiving(self, key: str, kind: type | tuple[type, ...] | None,
                   latest: bool | None) -> tuple[Any, bool]:
        """The message kind and latest-wins choice for ``key`` (its family's by default)."""
        fam = _topics.family(key)
        kind = KIND_OF.get(fam) if kind is None else kind
        latest = QOS[fam].latest if latest is None and fam in QOS else bool(latest)
        return kind, latest

    def _decoder(self, kind: type | tuple[type, ...] | None, key: str) -> Decoder:
        return Decoder(self._received, self._malformed, kind, key)

    # -- publishing
    def publisher(self, key: str, *, reliable: bool = False) -> Sender:
        """The (cached) :class:`Sender` for ``key``; ``reliable`` sends even a droppable
        family with congestion control BLOCK (the simulated clock's frames)."""
        with self._lock:
            sender = self._senders.get(key)
        if sender is None:
            sender = Sender(self.session, key, self._sent, reliable=reliable)
            with self._lock:
                sender = self._senders.setdefault(key, sender)
        return sender

    def publish(self, key: str, msg: Message) -> int:
        """Shortcut for ``publisher(key).put(msg)``."""
        return self.publisher(key).put(msg)

    # -- receiving
    def subscribe(self, key: str, kind: type[M] | tuple[type, ...] | None = None, *,
                  latest: bool | None = None, capacity: int = 4096,
                  stamped: bool = False) -> Inbox[M]:
        """An :class:`Inbox` of validated messages on ``key`` (wildcards allowed).

        ``kind`` defaults to the topic family's message class; ``latest`` to its
        QoS (True for frames). ``capacity`` is the Zenoh FIFO drained by the pump.
        ``stamped`` yields ``(arrival wall µs, message)`` pairs: when a sample
        reached this process, not when it was taken (a latest-wins frame may wait).
        Closing the inbox undeclares its subscription.
        """
        kind, latest = self._receiving(key, kind, latest)
        decoder = self._decoder(kind, key)
        inbox: Inbox[M] = Inbox(f"subscription {key}")
        slot = key if latest else None
        put = inbox.put

        def on_sample(sample: zenoh.Sample) -> None:
            arrival = time.time_ns() // 1000
            msg = decoder.decode(sample)
            if msg is None:
                return
            put((arrival, msg) if stamped else msg, slot)
            decoder.count()  # after the hand-off: the consumer is still waking up

        sub = self._subscription(key, channel(latest, capacity), on_sample, on_end=inbox.end)
        inbox.on_close(sub.close)
        return inbox

    def on(self, key: str, fn: Callable[..., Any], kind: type[M] | tuple[type, ...] | None = None,
           *, latest: bool | None = None, capacity: int = 4096,
           stamped: bool = False) -> Subscription:
        """Call ``fn(msg)`` for each valid message on ``key``, from one daemon thread.

        Messages of one subscription are delivered in order, never concurrently.
        An exception in ``fn`` is logged and counted, and delivery goes on.
        ``stamped`` calls ``fn(arrival wall µs, msg)``, the arrival taken before decoding.
        """
        kind, latest = self._receiving(key, kind, latest)
        decoder = self._decoder(kind, key)
        errors = self._cb_errors.labels(topic=_topics.label(key))

        def on_sample(sample: zenoh.Sample) -> None:
            arrival = time.time_ns() // 1000 if stamped else 0
            msg = decoder(sample)
            if msg is None:
                return
            try:
                if stamped:
                    fn(arrival, msg)
                else:
                    fn(msg)
            except Exception:
                errors.inc()
                log.exception("callback for %s failed", key)

        return self._subscription(key, channel(latest, capacity), on_sample)

    def on_raw(self, key: str, fn: Callable[[str, bytes, int], Any], *,
               capacity: int = 8192) -> Subscription:
        """Call ``fn(key, payload, arrival wall µs)`` for every sample, valid or not.

        For a recorder (the scorer's run log keeps even malformed payloads); samples
        are counted as received, and ``fn``'s exceptions are logged and counted.
        """
        errors = self._cb_errors.labels(topic=_topics.label(key))

        def on_sample(sample: zenoh.Sample) -> None:
            arrival = time.time_ns() // 1000
            try:
                fn(str(sample.key_expr), sample.payload.to_bytes(), arrival)
            except Exception:
                errors.inc()
                log.exception("raw callback for %s failed", key)

        return self._subscription(key, zenoh.handlers.FifoChannel(capacity), on_sample)

    # -- queries (the clock)
    def queryable(self, key: str, capacity: int = 256) -> Any:
        """A declared Zenoh queryable on ``key``: its ``handler.recv()`` yields queries."""
        try:
            return self.session.declare_queryable(key, zenoh.handlers.FifoChannel(capacity))
        except zenoh.ZError as exc:
            raise BusError(f"cannot declare a queryable on {key}: {exc}") from None

    def get(self, key: str, payload: bytes | None = None, timeout: float = 1.0) -> Any:
        """The replies to one query on ``key`` (an iterator, ended by ``timeout``)."""
        return self.session.get(key, payload=payload, timeout=timeout)

    # -- liveliness
    def watch_alive(self, on_change: Callable[[str, bool], None] | None = None) -> AliveWatcher:
        """Follow the run's liveliness tokens (existing ones are reported at once)."""
        key = self.topics.alive()

        def subscribe(on_sample: Callable[[zenoh.Sample], None]) -> Subscription:
            return self._subscription(key, zenoh.handlers.FifoChannel(1024), on_sample,
                                      liveliness=True, history=True)

        return AliveWatcher(subscribe, on_change)

    # -- lifecycle
    @property
    def closed(self) -> bool:
        return self.session.is_closed()

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent; wakes blocked recv)."""
        with self._lock:
            subs, self._subs = list(self._subs), []
            senders, self._senders = list(self._senders.values()), {}
        for s in subs:
            s.close()
        for p in senders:
            p.close()
        if self._warmup is not None:
            log.debug("shared-memory warm-up: %d bursts sent", self.warmup_bursts)
            self._warmup.close()
            self._warmup = None
        if self._token is not None:
            with contextlib.suppress(zenoh.ZError):
                self._token.undeclare()
            self._token = None
        self._finalizer()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self.closed else "open"
        return f"Bus(run={self.run!r}, service={self.service!r}, {state})"
