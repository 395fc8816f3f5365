"""The node loop every service runs: one bus, declared topics, typed events, a built-in stop.

    with Node(args, "compensator-kalman", SPEC) as node:
        node.subscribe("ticks"); node.subscribe("detections")
        out = node.publisher("stream", "kalman")
        for ev in node.events(drain_s=1.0):
            ...
        node.finish({"ticks": n})

`events()` yields every valid message of the node's subscriptions in arrival
order (latest-wins families, i.e. frames, keep only their newest and come when
nothing else waits). It ends by itself when the node is told to stop (SIGTERM,
SIGINT, a `shutdown` control) or, after `drain_s`, once the replayer's end of
stream has arrived; `finish()` then sends this node's own end of stream and lets
reliable messages leave before the session closes. A node may only subscribe to
and publish on the families its :class:`NodeSpec` declares (shared/contract.py).
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from .clock import ClockError, OffsetEstimate, measure_offset, now_us
from .contract import CONTRACT, REPLAYER, NodeSpec
from .messages import Control
from .settings import default
from .telemetry import Telemetry
from .transport import AliveWatcher, Bus, BusConfig, Sender, Subscription

log = logging.getLogger("lasp.services")

FLUSH_S = 0.2  # time for reliable messages to leave before a session closes


def add_node_arguments(parser: argparse.ArgumentParser) -> None:
    """The options every service has (defaults from shared/settings.py and the environment)."""
    parser.add_argument("--run", default=default("LASP_RUN"),
                        help="run id: the key space lasp/<run>/... (env LASP_RUN)")
    parser.add_argument("--metrics-port", type=int, default=int(default("LASP_METRICS_PORT")),
                        help="Prometheus /metrics port, 0 = off (env LASP_METRICS_PORT)")
    parser.add_argument("--log-level", default=default("LASP_LOG_LEVEL"))
    parser.add_argument("--upstream-timeout", type=_non_negative,
                        default=float(default("LASP_UPSTREAM_TIMEOUT")),
                        help="seconds the replayer may be gone (its liveliness token) before "
                        "this service ends its run; rides out a router restart "
                        "(env LASP_UPSTREAM_TIMEOUT)")
    BusConfig.add_arguments(parser)


def _non_negative(v: str) -> float:
    try:
        x = float(v)
    except ValueError:
        x = -1.0
    if not x >= 0:
        raise argparse.ArgumentTypeError(f"must be a number of seconds >= 0, got {v!r}")
    return x


def setup_logging(level: str, service: str) -> None:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format=f"%(asctime)s {service} %(levelname)s %(message)s")


@dataclass(frozen=True, slots=True)
class Event:
    """One received message: its family, the message, and when it reached this process."""

    family: str
    message: Any
    arrival_us: int


class _Mailbox:
    """Events of every subscription in arrival order; latest-wins families in one slot each.

    Same hand-off as the transport's Inbox: a deque under a plain lock and a second
    C-level lock as the "something may be waiting" signal, no Condition on the path.
    """

    def __init__(self) -> None:
        self._items: deque[Event] = deque()
        self._latest: dict[str, Event] = {}
        self.overwritten: dict[str, int] = {}
        self._lock = threading.Lock()
        self._ready = threading.Lock()
        self._ready.acquire()

    def _signal(self) -> None:
        try:  # noqa: SIM105 (hot path: no contextlib)
            self._ready.release()
        except RuntimeError:
            pass

    def put(self, ev: Event, latest: bool) -> None:
        with self._lock:
            if latest:
                if ev.family in self._latest:
                    self.overwritten[ev.family] = self.overwritten.get(ev.family, 0) + 1
                self._latest[ev.family] = ev
            else:
                self._items.append(ev)
        self._signal()

    def get(self, timeout: float) -> Event | None:
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                if self._items:
                    ev = self._items.popleft()
                elif self._latest:
                    ev = self._latest.pop(next(iter(self._latest)))
                else:
                    ev = None
                more = bool(self._items or self._latest)
            if ev is not None:
                if more:
                    self._signal()
                return ev
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not self._ready.acquire(timeout=remaining):
                return None

    def wake(self) -> None:
        self._signal()

    def __len__(self) -> int:
        with self._lock:
            return len(self._items) + len(self._latest)


class Node:
    """A running service: its metrics, its bus, its declared topics and its event loop."""

    def __init__(self, args: argparse.Namespace, name: str, spec: NodeSpec, *,
                 bus_config: BusConfig | None = None) -> None:
        setup_logging(args.log_level, name)
        self.name, self.spec, self.run = name, spec, args.run
        self.stop = threading.Event()  # stop now: a signal or a shutdown control
        self.ended = threading.Event()  # the replayer's end of stream has arrived
        self.lost = threading.Event()  # the replayer was gone longer than upstream_timeout
        self.upstream_timeout = float(getattr(args, "upstream_timeout", 5.0))
        self._gone_since: float | None = None
        self.alive: AliveWatcher | None = None
        self._alive_listeners: list[Callable[[str, bool], None]] = []
        self.clock: OffsetEstimate | None = None
        self._mail = _Mailbox()
        self._previous: dict[int, Any] = {}
        self.telemetry = Telemetry(name, port=args.metrics_port or None)
        try:
            if self.telemetry.port:
                log.info("metrics on :%d/metrics", self.telemetry.port)
            self.bus = Bus(bus_config or BusConfig.from_args(args), args.run, name,
                           telemetry=self.telemetry)
        except BaseException:
            self.telemetry.close()
            raise
        self._subs: list[Subscription] = []
        if "control" in spec.subscribes:
            self._subscribe_control()
        if "alive" in spec.subscribes:
            self.alive = self.bus.watch_alive(self._on_alive)

    def on_alive(self, fn: Callable[[str, bool], None]) -> None:
        """Also call `fn(service, up)` on every liveliness change (on the watcher's thread),
        starting with an `up` for each service alive now."""
        self._alive_listeners.append(fn)
        for service in sorted(self.alive.alive if self.alive else ()):
            fn(service, True)

    def _on_alive(self, service: str, up: bool) -> None:
        for fn in list(self._alive_listeners):
            try:
                fn(service, up)
            except Exception:
                log.exception("liveliness listener failed")
        if service != REPLAYER or self.name == REPLAYER:
            return
        if up:
            if self._gone_since is not None:
                log.info("the replayer is back after %.1f s",
                         time.monotonic() - self._gone_since)
            self._gone_since = None
        else:
            self._gone_since = time.monotonic()
            log.warning("the replayer is gone; waiting %.1f s for it", self.upstream_timeout)
        self._mail.wake()

    def _upstream_lost(self) -> bool:
        """The replayer has been gone for longer than `upstream_timeout` (then `lost` is set)."""
        since = self._gone_since
        if since is not None and not self.ended.is_set() and not self.lost.is_set() and (
                time.monotonic() - since > self.upstream_timeout):
            log.warning("the replayer has been gone %.1f s without its end of stream: ending",
                        time.monotonic() - since)
            self.lost.set()
        return self.lost.is_set()

    # -- lifecycle
    def __enter__(self) -> Node:
        self._previous = {s: signal.signal(s, self._on_signal)
                          for s in (signal.SIGTERM, signal.SIGINT)}
        return self

    def __exit__(self, *exc: object) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)
        self.bus.close()
        self.telemetry.close()

    def _on_signal(self, signum: int, _frame: object) -> None:
        log.info("signal %d: stopping", signum)
        self.stop.set()
        self._mail.wake()

    # -- topics
    def key(self, family: str, name: str = "*") -> str:
        """The key expression of `family` in this run (`name`: worker, method or service)."""
        attr = getattr(self.bus.topics, family)
        return attr(name) if callable(attr) else attr

    def subscribe(self, family: str, name: str = "*") -> None:
        """Deliver `family`'s valid messages (of `name`, for per-name families) to events()."""
        self.spec.check_subscribe(family)
        if family == "control":
            return  # always subscribed: the loop needs it
        self._subs.append(self._feed(family, name))

    def _feed(self, family: str, name: str) -> Subscription:
        latest = CONTRACT[family].latest
        put = self._mail.put

        def deliver(arrival: int, msg: Any) -> None:
            put(Event(family, msg, arrival), latest)

        return self.bus.on(self.key(family, name), deliver, stamped=True)

    def _subscribe_control(self) -> None:
        def deliver(arrival: int, msg: Control) -> None:
            if msg.op == "shutdown":
                self.stop.set()
            elif msg.op == "end_of_stream" and msg.sender == REPLAYER:
                self.ended.set()
            self._mail.put(Event("control", msg, arrival), False)

        self.bus.on(self.key("control"), deliver, stamped=True)

    def publisher(self, family: str, name: str | None = None) -> Sender:
        """The sender for `family` (per-name families need `name`)."""
        self.spec.check_publish(family)
        return self.bus.publisher(self.key(family, name) if name else self.key(family))

    def watch_alive(self, on_change: Callable[[str, bool], None] | None = None) -> AliveWatcher:
        """A watcher of the run's liveliness tokens of its own (callbacks on its thread)."""
        self.spec.check_subscribe("alive")
        return self.bus.watch_alive(on_change)

    def record(self, family: str, fn: Callable[[str, bytes, int], Any]) -> None:
        """Call `fn(key, payload, arrival µs)` for every sample of `family`, valid or not."""
        self.spec.check_subscribe(family)
        self._subs.append(self.bus.on_raw(self.key(family), fn))

    # -- the loop
    def events(self, drain_s: float = 0.0, idle_s: float = 0.2) -> Iterator[Event]:
        """Every event until stopped, or until `drain_s` after the replayer's end of stream
        (or after it was gone for longer than `upstream_timeout`)."""
        end_at: float | None = None
        while not self.stop.is_set():
            if (self.ended.is_set() or self._upstream_lost()) and end_at is None:
                end_at = time.monotonic() + drain_s
            if end_at is not None and time.monotonic() >= end_at and not len(self._mail):
                return
            wait = idle_s if end_at is None else max(0.0, min(idle_s, end_at - time.monotonic()))
            ev = self._mail.get(wait)
            if ev is not None:
                yield ev

    def wait(self, seconds: float) -> bool:
        """Sleep up to `seconds`; True if the node was told to stop meanwhile."""
        return self.stop.wait(seconds)

    @property
    def overwritten(self) -> dict[str, int]:
        """Latest-wins messages replaced by newer ones before they were taken."""
        return dict(self._mail.overwritten)

    def measure_clock_offset(self, on_done: Callable[[OffsetEstimate], None] | None = None
                             ) -> None:
        """Measure the clock offset to the replayer in the background (sets `clock`)."""

        def measure() -> None:
            try:
                self.clock = measure_offset(self.bus, self.run)
            except ClockError as exc:
                log.warning("no clock offset (%s); assuming 0", exc)
                return
            log.info("clock offset to the replayer %d us (delay %d us)",
                     self.clock.offset_us, self.clock.delay_us)
            if on_done is not None:
                on_done(self.clock)

        threading.Thread(target=measure, name="lasp-clock-offset", daemon=True).start()

    def finish(self, counts: dict[str, int]) -> None:
        """Send this node's end of stream with its counts and let it leave."""
        self.publisher("control").put(
            Control(op="end_of_stream", sender=self.name, wall=now_us(), counts=counts))
        time.sleep(FLUSH_S)


def wait_for_services(node: Node, names: list[str], timeout: float) -> bool:
    """Wait until every service in `names` holds its liveliness token (False: stopped or
    timed out, the missing ones logged)."""
    if not names:
        return True
    own = node.alive is None  # the node's own watcher serves when it has one
    watcher = node.watch_alive() if own else node.alive
    deadline = time.monotonic() + timeout
    try:
        for name in names:
            while not watcher.wait(name, True, timeout=0.5):
                if node.stop.is_set():
                    return False
                if time.monotonic() > deadline:
                    missing = sorted(set(names) - set(watcher.alive))
                    log.error("services not up after %.0f s: %s", timeout, ", ".join(missing))
                    return False
        log.info("all up: %s", ", ".join(names))
        return True
    finally:
        if own:
            watcher.close()
