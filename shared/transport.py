"""The bus: a Zenoh session with the project's QoS, validation, liveliness and metrics.

    from lasp.shared.transport import Bus, BusConfig
    with Bus(BusConfig.from_env(), run="r1", service="worker-0") as bus:
        frames = bus.subscribe(bus.topics.frames)            # latest-wins inbox
        out = bus.publisher(bus.topics.detections("worker-0"))
        for frame in frames:                                  # ends when the bus closes
            out.put(make_detections(frame))

Design points (measured on eclipse-zenoh 1.10.2, see the tests and bench/):

* **QoS per topic family** (:data:`QOS`): frames are ``CongestionControl.DROP``
  and express; ticks, detections, stream outputs and control are reliable with
  ``BLOCK`` — never dropped by Zenoh.
* **Receiving**: each subscription has a Zenoh channel (``RingChannel(1)`` for
  frames, so a slow consumer always gets the newest; ``FifoChannel`` for the
  rest) drained by a *daemon* pump thread that decodes and validates each sample
  (a malformed one is counted in ``lasp_messages_malformed_total{topic}``, logged
  in one line, and dropped) and hands it to a Python mailbox or callback. Why not
  ``handler.recv()`` in the caller: it can neither time out nor be interrupted
  by Ctrl-C. Why not Zenoh's Python callbacks: they run on a non-daemon thread
  that keeps a process alive if its session is never closed; the direct ones
  (``Callback(indirect=False)``, run on Zenoh's network thread) were measured
  no faster for a 92 kB frame (the sample reaches Python as late; the consumer
  still wakes up) and would stall the link on the GIL. Reliable
  mailboxes are unbounded (memory grows behind a stalled consumer rather than
  anything being lost, and Zenoh never back-pressures a publisher for 5 s into
  closing the link).
* **Liveliness**: a token ``lasp/<run>/alive/<service>`` per bus; the link
  lease (:attr:`BusConfig.lease_ms`, default 1 s) is what a *peer* uses to
  judge this process, so a hung (SIGSTOPped) process' token vanishes after
  about one lease. Each process must set it — the observer's own lease does
  not help (10 s default measured).
* **Shared-memory warm-up**: a bus with a service name sends a few small payloads
  to every other for each liveliness token it sees, so the first real messages
  between two processes do not pay Zenoh's shared-memory set-up (``shm_warmup.py``).
* **Closing**: :meth:`Bus.close` (or the ``with`` block) undeclares everything
  and closes the session; blocked ``recv`` calls raise :class:`BusClosed`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import threading
import time
import weakref
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import zenoh

from . import topics as _topics
from .contract import CONTRACT, MESSAGE_OF, Family
from .messages import Message, MessageError, decode, encode
from .pump import pump_thread
from .shm_warmup import ShmWarmup
from .telemetry import Telemetry
from .topics import Topics

log = logging.getLogger(__name__)

M = TypeVar("M")
SIGNAL_POLL_S = 0.25  # a blocking recv wakes this often, so Ctrl-C reaches the main thread

__all__ = [
    "ENV_VARS", "KIND_OF", "QOS", "AliveWatcher", "Bus", "BusClosed", "BusConfig", "BusError",
    "Inbox", "Qos", "Sender", "Subscription",
]


class BusError(RuntimeError):
    """The session could not be opened or used (bad endpoint, port in use...)."""


class BusClosed(BusError):
    """The bus (or this subscription) is closed: no more messages will come."""


# -- configuration -------------------------------------------------------------------------


def _flag(v: str) -> bool:
    if v.strip().lower() in ("1", "true", "yes", "on"):
        return True
    if v.strip().lower() in ("0", "false", "no", "off", ""):
        return False
    raise ValueError(f"{v!r} is not a boolean (1/0, true/false)")


def _endpoints(v: str | None) -> tuple[str, ...] | None:
    return None if v is None else tuple(e.strip() for e in v.split(",") if e.strip())


ENV_VARS: dict[str, str] = {
    "mode": "LASP_ZENOH_MODE", "listen": "LASP_ZENOH_LISTEN", "connect": "LASP_ZENOH_CONNECT",
    "multicast_scouting": "LASP_ZENOH_MULTICAST", "shared_memory": "LASP_ZENOH_SHM",
    "lease_ms": "LASP_ZENOH_LEASE_MS", "user": "LASP_ZENOH_USER",
    "password": "LASP_ZENOH_PASSWORD", "auth_file": "LASP_ZENOH_AUTH_FILE",
}
AUTH = ("user", "password", "auth_file")  # Zenoh's transport/auth/usrpwd, empty = off


SHM_MODE = "init"


@dataclass(frozen=True)
class BusConfig:
    """How to join the Zenoh network.

    ``listen``/``connect`` None keeps Zenoh's default (a peer listens on a random
    TCP port, a router on 7447, nobody connects). Tests use
    ``listen=("tcp/127.0.0.1:<free port>",)`` and ``multicast_scouting=False``.
    ``extra`` holds raw ``(key, json5 value)`` overrides applied last.

    Authentication (Zenoh's user-password, ``transport/auth/usrpwd``): a session with
    ``user``/``password`` presents them on every link; one with ``auth_file`` (lines
    ``user:password``, the router's) refuses any link whose credentials are not in it.
    The password is kept out of the repr, which services log.
    """

    mode: str = "peer"  # peer | client | router
    listen: tuple[str, ...] | None = None
    connect: tuple[str, ...] | None = None
    multicast_scouting: bool = True
    shared_memory: bool = True  # both ends need it; large payloads on one host skip the socket
    lease_ms: int = 1000  # how long peers wait on a silent (hung) process
    keep_alive: int = 4  # keep-alives per lease
    extra: tuple[tuple[str, str], ...] = ()
    user: str | None = None
    password: str | None = field(default=None, repr=False)
    auth_file: str | None = None  # the credentials this session accepts from others

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"mode {self.mode!r} is not peer, client or router")
        if self.lease_ms < 100 or self.keep_alive < 1:
            raise ValueError("lease_ms must be >= 100 and keep_alive >= 1")
        if bool(self.user) != bool(self.password):
            raise ValueError("user and password go together (LASP_ZENOH_USER/_PASSWORD)")
        for eps in (self.listen or (), self.connect or ()):
            if isinstance(eps, str) or any("/" not in e for e in eps):
                raise ValueError(f"endpoints must be '<proto>/<address>' strings, got {eps!r}")

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None, **overrides: Any) -> BusConfig:
        """From ``LASP_ZENOH_*`` variables (endpoints comma-separated); ``overrides`` win."""
        env = os.environ if env is None else env
        kw: dict[str, Any] = {}
        names = ENV_VARS
        if names["mode"] in env:
            kw["mode"] = env[names["mode"]].strip()
        for k in ("listen", "connect"):
            if names[k] in env:
                kw[k] = _endpoints(env[names[k]])
        for k in ("multicast_scouting", "shared_memory"):
            if names[k] in env:
                kw[k] = _flag(env[names[k]])
        if names["lease_ms"] in env:
            kw["lease_ms"] = int(env[names["lease_ms"]])
        for k in AUTH:
            if env.get(names[k]):
                kw[k] = env[names[k]]
        kw.update(overrides)
        return cls(**kw)

    @staticmethod
    def add_arguments(parser: argparse.ArgumentParser) -> None:
        """``--zenoh-mode/--zenoh-listen/--zenoh-connect/--no-multicast/--no-shm/--lease-ms``."""
        g = parser.add_argument_group("zenoh (defaults from LASP_ZENOH_* variables)")
        g.add_argument("--zenoh-mode", choices=("peer", "client", "router"))
        g.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT")
        g.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT")
        g.add_argument("--no-multicast", action="store_true", help="disable multicast scouting")
        g.add_argument("--no-shm", action="store_true", help="disable shared memory")
        g.add_argument("--lease-ms", type=int, help="link lease (liveliness timeout), ms")

    @classmethod
    def from_args(cls, ns: argparse.Namespace, env: Mapping[str, str] | None = None) -> BusConfig:
        """Environment first, then the command line flags of :meth:`add_arguments`."""
        kw: dict[str, Any] = {}
        if ns.zenoh_mode:
            kw["mode"] = ns.zenoh_mode
        if ns.zenoh_listen:
            kw["listen"] = tuple(ns.zenoh_listen)
        if ns.zenoh_connect:
            kw["connect"] = tuple(ns.zenoh_connect)
        if ns.no_multicast:
            kw["multicast_scouting"] = False
        if ns.no_shm:
            kw["shared_memory"] = False
        if ns.lease_ms:
            kw["lease_ms"] = ns.lease_ms
        return cls.from_env(env, **kw)

    def items(self) -> list[tuple[str, str]]:
        """The Zenoh config keys this sets, as (key, json5) pairs."""
        out = [
            ("mode", json.dumps(self.mode)),
            ("scouting/multicast/enabled", json.dumps(self.multicast_scouting)),
            ("transport/shared_memory/enabled", json.dumps(self.shared_memory)),
            # Set up shared memory when the session opens (~20 ms once), not on the first
            # large message: lazily, one put among a publisher's first few stalled 6-150 ms
            # here (bench/bench_shm_first.py), a late answer at the start of every run.
            ("transport/shared_memory/mode", json.dumps(SHM_MODE)),
            ("transport/link/tx/lease", str(int(self.lease_ms))),
            ("transport/link/tx/keep_alive", str(int(self.keep_alive))),
        ]
        if self.listen is not None:
            out.append(("listen/endpoints", json.dumps(list(self.listen))))
        if self.connect is not None:
            out.append(("connect/endpoints", json.dumps(list(self.connect))))
            # Redial a lost router within ~1 s (Zenoh's default backs off to 4 s), well
            # inside a node's upstream timeout: a router restart is ridden out.
            out.append(("connect/retry", json.dumps(RECONNECT)))
        for k in AUTH:
            value = getattr(self, k)
            if value:
                key = "dictionary_file" if k == "auth_file" else k
                out.append((f"transport/auth/usrpwd/{key}", json.dumps(value)))
        return out + list(self.extra)

    def to_zenoh(self) -> zenoh.Config:
        cfg = zenoh.Config()
        for key, value in self.items():
            try:
                cfg.insert_json5(key, value)
            except Exception as exc:  # zenoh raises ZError or ValueError here
                shown = "***" if key.endswith("password") else value
                raise BusError(f"zenoh config {key}={shown}: {exc}") from None
        return cfg


RECONNECT = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 1.5}


# -- QoS -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Qos:
    congestion: zenoh.CongestionControl
    express: bool
    priority: zenoh.Priority
    latest: bool  # receive side: ring of one (latest wins) instead of a FIFO


def _qos(fam: Family) -> Qos:
    cc = zenoh.CongestionControl.BLOCK if fam.reliable else zenoh.CongestionControl.DROP
    return Qos(cc, fam.express, getattr(zenoh.Priority, fam.priority), latest=fam.latest)


# QoS and message class per family, from the one contract table (shared/contract.py).
QOS: dict[str, Qos] = {n: _qos(f) for n, f in CONTRACT.items() if f.message is not None}
KIND_OF: dict[str, type] = dict(MESSAGE_OF)


# -- receiving -------------------------------------------------------------------------------


class _Decoder:
    """Decode + validate + count; one log line per dropped message (then throttled).

    ``decode(sample)`` returns the message (or None: dropped) without counting it
    as received; ``count()`` does that, so an inbox can hand the message over
    first and count while its consumer wakes up. ``__call__`` does both.
    """

    LOG_FIRST = 20
    LOG_EVERY = 1000

    def __init__(self, bus: Bus, kind: type | tuple[type, ...] | None, key: str | None = None
                 ) -> None:
        self._bus = bus
        self._kind = kind
        self._labels: dict[str, tuple[Any, Any]] = {}
        # A subscription without wildcards has one key: no per-sample key string needed.
        self._fixed = None if key is None or "*" in key else self._counters(key)
        self._last: tuple[Any, Any] = (None, None)
        self.malformed = 0

    def _counters(self, key: str) -> tuple[Any, Any]:
        c = self._labels.get(key)
        if c is None:
            try:
                lab = _topics.label(key)
            except ValueError:
                lab = "other"
            c = (self._bus._received.labels(topic=lab), self._bus._malformed.labels(topic=lab))
            self._labels[key] = c
        return c

    def decode(self, sample: zenoh.Sample) -> Any:
        counters = self._fixed
        if counters is None:
            counters = self._counters(str(sample.key_expr))
        self._last = counters
        try:
            return decode(sample.payload.to_bytes(), self._kind)
        except MessageError as err:
            received, malformed = counters
            received.inc()
            malformed.inc()
            self.malformed += 1
            n = self.malformed
            if n <= self.LOG_FIRST or n % self.LOG_EVERY == 0:
                more = f" ({n} so far)" if n >= self.LOG_FIRST else ""
                log.warning("dropped malformed message on %s: %s%s", sample.key_expr, err, more)
            return None

    def count(self) -> None:
        """Count the sample :meth:`decode` just accepted as received."""
        self._last[0].inc()

    def __call__(self, sample: zenoh.Sample) -> Any:
        msg = self.decode(sample)
        if msg is not None:
            self.count()
        return msg


class Subscription:
    """A live subscription; :meth:`close` undeclares it (the bus closes all on exit)."""

    def __init__(self, bus: Bus, key: str, handler: Any, on_item: Callable[[Any], None],
                 liveliness: bool = False, history: bool = False) -> None:
        self.key = key
        self._bus = bus
        self._ended = threading.Event()
        try:
            if liveliness:
                self._sub = bus.session.liveliness().declare_subscriber(
                    key, handler, history=history)
            else:
                self._sub = bus.session.declare_subscriber(key, handler)
        except zenoh.ZError as exc:
            raise BusError(f"cannot subscribe to {key}: {exc}") from None
        self._thread = pump_thread(self._sub.handler, on_item, self._on_end, f"lasp-sub {key}")
        bus._register(self)

    def _on_end(self) -> None:
        self._ended.set()

    @property
    def closed(self) -> bool:
        return self._ended.is_set()

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):  # already undeclared with the session
            self._sub.undeclare()
        self._bus._unregister(self)


class Inbox(Subscription, Generic[M]):
    """Validated messages of one key expression, waiting to be taken.

    ``latest=True`` keeps only the newest message (frames); otherwise every
    message is kept in order. ``recv`` blocks (interruptibly) up to ``timeout``
    seconds and returns None on timeout; it raises :class:`BusClosed` once the
    subscription is closed and drained. Iterating yields messages until then.

    Hand-off from the pump thread: a deque under a plain lock plus a second
    lock used as a binary "something may be waiting" signal (released by the
    pump, acquired by ``recv``). Both are C-level locks, so the wake-up runs no
    Python code of ``threading.Condition`` — on a loaded 2-vCPU host that code,
    run with cold caches after every wait, was most of the hand-off's cost.
    """

    def __init__(self, bus: Bus, key: str, kind: type | tuple[type, ...] | None, *,
                 latest: bool, capacity: int, stamped: bool = False) -> None:
        self.latest = latest
        self.stamped = stamped  # items are (arrival wall µs, message): when it reached us
        self.overwritten = 0  # messages replaced by a newer one before being taken
        self._items: deque[M] = deque()
        self._lock = threading.Lock()  # guards _items (latest-wins replaces under it)
        self._ready = threading.Lock()  # held = "nothing new"; released by the pump
        self._ready.acquire()
        self._decoder = _Decoder(bus, kind, key)
        handler = zenoh.handlers.RingChannel(1) if latest else zenoh.handlers.FifoChannel(capacity)
        super().__init__(bus, key, handler, self._on_sample)

    @property
    def malformed(self) -> int:
        return self._decoder.malformed

    def _signal(self) -> None:
        try:  # noqa: SIM105 (contextlib.suppress is Python code; this is the hot path)
            self._ready.release()
        except RuntimeError:  # already signalled
            pass

    def _on_sample(self, sample: zenoh.Sample) -> None:
        arrival = time.time_ns() // 1000
        decoder = self._decoder
        msg = decoder.decode(sample)
        if msg is None:
            return
        self._deliver((arrival, msg) if self.stamped else msg)
        decoder.count()  # after the hand-off: the consumer is still waking up

    def _deliver(self, item: Any) -> None:
        with self._lock:
            if self.latest and self._items:
                self._items.clear()
                self.overwritten += 1
            self._items.append(item)
        self._signal()

    def _on_end(self) -> None:
        super()._on_end()
        self._signal()

    def recv(self, timeout: float | None = None) -> M | None:
        deadline = None
        while True:
            with self._lock:
                if self._items:
                    item = self._items.popleft()
                    if self._items:
                        self._signal()  # more left: leave the signal up for the next taker
                    return item
            if self._ended.is_set():
                self._signal()  # wake any other waiter too
                raise BusClosed(f"subscription {self.key} is closed")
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

    def try_recv(self) -> M | None:
        with self._lock:
            return self._items.popleft() if self._items else None

    def peek(self) -> M | None:
        """The next message without taking it (None if there is none)."""
        with self._lock:
            return self._items[0] if self._items else None

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[M]:
        while True:
            try:
                msg = self.recv()
            except BusClosed:
                return
            if msg is not None:
                yield msg


class AliveWatcher:
    """Which services of the run hold a liveliness token, updated as they come and go.

    ``on_change(service, alive)`` is called from the watcher's thread.
    """

    def __init__(self, bus: Bus, on_change: Callable[[str, bool], None] | None = None) -> None:
        self._cond = threading.Condition()
        self._alive: set[str] = set()
        self._on_change = on_change
        self.events: list[tuple[int, str, bool]] = []  # (wall µs, service, alive)
        self._sub = Subscription(bus, bus.topics.alive(), zenoh.handlers.FifoChannel(1024),
                                 self._on_sample, liveliness=True, history=True)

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


# -- sending ----------------------------------------------------------------------------------


class Sender:
    """A declared publisher on one key with its family's QoS; ``put`` encodes and sends."""

    def __init__(self, bus: Bus, key: str) -> None:
        fam = _topics.family(key)
        if fam not in QOS:
            raise BusError(f"{key}: the {fam!r} topic is not published with a Sender")
        if "*" in key:
            raise BusError(f"{key}: cannot publish on a wildcard key")
        self.key = key
        self.qos = QOS[fam]
        self._sent = bus._sent.labels(topic=_topics.label(key))
        try:
            self._pub = bus.session.declare_publisher(
                key, congestion_control=self.qos.congestion, express=self.qos.express,
                priority=self.qos.priority, reliability=zenoh.Reliability.RELIABLE,
            )
        except zenoh.ZError as exc:
            raise BusError(f"cannot publish on {key}: {exc}") from None

    def put(self, msg: Message) -> int:
        """Encode and send ``msg``; returns the payload size in bytes."""
        payload = encode(msg)
        self.put_bytes(payload)
        return len(payload)

    def put_bytes(self, payload: bytes) -> None:
        """Send raw bytes (already encoded; tests use it to send garbage)."""
        try:
            self._pub.put(payload)
        except zenoh.ZError as exc:
            raise BusClosed(f"cannot publish on {self.key}: {exc}") from None
        self._sent.inc()

    @property
    def matched(self) -> bool:
        """Whether any subscriber currently matches this publisher."""
        try:
            return bool(self._pub.matching_status.matching)
        except zenoh.ZError:
            return False

    def wait_matched(self, timeout: float) -> bool:
        """Poll until a subscriber matches (start-up synchronisation); False on timeout."""
        deadline = time.monotonic() + timeout
        while not self.matched:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._pub.undeclare()


# -- the bus ----------------------------------------------------------------------------------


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
                if config.shared_memory:  # its sink before the token (shared/shm_warmup.py)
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
    def _register(self, sub: Subscription) -> None:
        with self._lock:
            self._subs.append(sub)
            self._pumps[:] = [t for t in self._pumps if t.is_alive()]
            self._pumps.append(sub._thread)

    def _unregister(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    # -- publishing
    def publisher(self, key: str) -> Sender:
        """The (cached) :class:`Sender` for ``key``."""
        with self._lock:
            sender = self._senders.get(key)
        if sender is None:
            sender = Sender(self, key)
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
        """
        fam = _topics.family(key)
        kind = KIND_OF.get(fam) if kind is None else kind
        latest = QOS[fam].latest if latest is None and fam in QOS else bool(latest)
        return Inbox(self, key, kind, latest=latest, capacity=capacity, stamped=stamped)

    def on(self, key: str, fn: Callable[..., Any], kind: type[M] | tuple[type, ...] | None = None,
           *, latest: bool | None = None, capacity: int = 4096,
           stamped: bool = False) -> Subscription:
        """Call ``fn(msg)`` for each valid message on ``key``, from one daemon thread.

        Messages of one subscription are delivered in order, never concurrently.
        An exception in ``fn`` is logged and counted, and delivery goes on.
        ``stamped`` calls ``fn(arrival wall µs, msg)``, the arrival taken before decoding.
        """
        fam = _topics.family(key)
        kind = KIND_OF.get(fam) if kind is None else kind
        latest = QOS[fam].latest if latest is None and fam in QOS else bool(latest)
        decoder = _Decoder(self, kind, key)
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

        handler = zenoh.handlers.RingChannel(1) if latest else zenoh.handlers.FifoChannel(capacity)
        return Subscription(self, key, handler, on_sample)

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

        return Subscription(self, key, zenoh.handlers.FifoChannel(capacity), on_sample)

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
        return AliveWatcher(self, on_change)

    def alive_now(self, timeout: float = 1.0) -> set[str]:
        """A one-shot snapshot of the services alive in this run."""
        out = set()
        for reply in self.session.liveliness().get(self.topics.alive(), timeout=timeout):
            if reply.ok is not None:
                out.add(_topics.leaf(str(reply.ok.key_expr)))
        return out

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

