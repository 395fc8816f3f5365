"""The node loop every service runs: one bus, declared topics, typed events, a built-in stop.

    with Node(NodeConfig(run="r1"), "compensator-kalman", SPEC) as node:
        node.subscribe("ticks"); node.subscribe("detections")
        out = node.publisher("stream", "kalman")
        for ev in node.events(drain_s=1.0):
            ...
        node.finish({"ticks": n})

`events()` yields the events of the node's subscriptions in arrival order from one
:class:`~lasp.shared.bus.Inbox` (latest-wins families, i.e. frames, keep only their
newest and come when nothing else waits). It ends by itself when the node is told
to stop (SIGTERM, SIGINT, a `shutdown` control) or, after `drain_s`, once the
replayer's end of stream has arrived; `finish()` then sends this node's own end of
stream and lets reliable messages leave before the session closes.

The harness families (control, liveliness, shared-memory warm-up) are the node's
own: :func:`node_spec` adds them to what a service declares, the node subscribes
to control and watches liveliness by itself. Beyond them a node may only use the
families its :class:`NodeSpec` declares (shared/contract.py).
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from .bus import AliveWatcher, Bus, BusClosed, BusConfig, Inbox, Sender, Subscription
from .clock import (
    ClockError,
    ClockServer,
    OffsetEstimate,
    VirtualClock,
    measure_offset,
    now_us,
    use_virtual_clock,
    virtual_clock,
)
from .contract import CONTRACT, MEMBERS, REPLAYER, ContractError, NodeSpec
from .messages import Control, MessageError, decode
from .settings import CLOCKS, SETTINGS, wait_seconds
from .simclock.member import SimMember
from .simclock.streams import COUNTED, SIM_ORIGIN_US, label_of
from .telemetry import Telemetry
from .topics import label

log = logging.getLogger("lasp.services")

FLUSH_S = 0.2  # time for reliable messages to leave before a session closes
HARNESS = ("control", "alive", "warmup")  # every node's own families, where its role has them
SIM = ("advance", "done")  # the simulated clock's barrier (shared/simclock/), by role
FOLLOWERS = ("detector", "compensator", "scorer")  # roles whose run ends with the replayer's
# How long a follower cut off from the router (its own liveliness token gone: a router
# restart, a network cut) waits for its link before it ends its run. While it is cut off,
# the replayer's absence says nothing about the replayer, so the upstream timeout does not
# run: under an orchestrator a router restart takes the engine's restart delay, the
# container's start and the redial (5.2 s measured under Docker Swarm, past the 5 s default).
LINK_WAIT_S = 60.0


def node_spec(role: str, subscribes: tuple[str, ...] = (),
              publishes: tuple[str, ...] = ()) -> NodeSpec:
    """`role`'s declaration: its own families plus the harness and barrier families the
    contract gives the role (so no service has to repeat them)."""

    def plus(own: tuple[str, ...], side: str) -> tuple[str, ...]:
        extra = (f for f in (*HARNESS, *SIM)
                 if role in getattr(CONTRACT[f], side) and f not in own)
        return (*own, *extra)

    return NodeSpec(role, plus(subscribes, "subscribers"), plus(publishes, "publishers"))


def _setting(env: str) -> str:
    return SETTINGS[env].default


@dataclass(frozen=True)
class NodeConfig:
    """What every node is started with; the defaults are shared/settings.py's."""

    run: str = _setting("LASP_RUN")  # the key space lasp/<run>/...
    bus: BusConfig = field(default_factory=BusConfig)
    metrics_port: int = int(_setting("LASP_METRICS_PORT"))  # Prometheus /metrics, 0 = off
    log_level: str = _setting("LASP_LOG_LEVEL")
    # seconds the replayer may be gone (its liveliness token) before this node ends its
    # run: long enough to ride out a router restart
    upstream_timeout: float = float(_setting("LASP_UPSTREAM_TIMEOUT"))
    # wall, or sim: every node on the virtual clock of the barrier (shared/simclock/)
    clock: str = _setting("LASP_CLOCK")

    def __post_init__(self) -> None:
        wait_seconds(self.upstream_timeout)
        if self.clock not in CLOCKS:
            raise ValueError(f"clock must be one of {CLOCKS}, not {self.clock!r}")


def setup_logging(level: str, service: str) -> None:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format=f"%(asctime)s {service} %(levelname)s %(message)s")


@dataclass(frozen=True, slots=True)
class Event:
    """One received message: its family, the message, and when it reached this process."""

    family: str
    message: Any
    arrival_us: int


@dataclass(frozen=True, slots=True)
class Raw:
    """A recorded sample (:meth:`Node.record`), as it came: valid or not."""

    key: str
    payload: bytes


@dataclass(frozen=True, slots=True)
class Liveliness:
    """A service's liveliness token appeared (`up`) or vanished."""

    service: str
    up: bool


class Node:
    """A running service: its metrics, its bus, its declared topics and its event loop."""

    def __init__(self, config: NodeConfig, name: str, spec: NodeSpec) -> None:
        setup_logging(config.log_level, name)
        self.name, self.run = name, config.run
        self.spec = node_spec(spec.role, spec.subscribes, spec.publishes)
        self.stop = threading.Event()  # stop now: a signal or a shutdown control
        self.ended = threading.Event()  # the replayer's end of stream has arrived
        self.lost = threading.Event()  # the replayer was gone longer than upstream_timeout
        self.upstream_timeout = config.upstream_timeout
        self._follows = spec.role in FOLLOWERS and name != REPLAYER
        self._gone_since: float | None = None  # the replayer's token went (monotonic s)
        self._cut_off_since: float | None = None  # this node's own token went: no link
        self.alive: AliveWatcher | None = None
        self._alive_lock = threading.Lock()  # the listeners, the events flag and _seen
        self._alive_listeners: list[Callable[[str, bool], None]] = []
        self._alive_events = False
        self._control_events = False
        self._seen: set[str] = set()  # alive, as the listeners were told
        self.clock: OffsetEstimate | None = None
        self._inbox: Inbox[Event] = Inbox(f"node {name}")
        self._previous: dict[int, Any] = {}
        self.telemetry = Telemetry(name, port=config.metrics_port or None)
        # the simulated clock: every stamp on the virtual clock, counted sends, and for a
        # barrier member its side of the rounds (shared/simclock/member.py)
        self.sim: SimMember | None = None
        self.sim_sent: dict[str, int] = {}  # stream -> messages this node has sent
        self._sim_clock = config.clock == "sim"
        if self._sim_clock and virtual_clock() is None:
            use_virtual_clock(VirtualClock(SIM_ORIGIN_US))
        try:
            if self.telemetry.port:
                log.info("metrics on :%d/metrics", self.telemetry.port)
            self.bus = Bus(config.bus, config.run, name, telemetry=self.telemetry)
        except BaseException:
            self.telemetry.close()
            raise
        self._subs: list[Subscription] = []
        if "control" in self.spec.subscribes:
            self._subscribe_control()
        if "alive" in self.spec.subscribes:
            self.alive = self.bus.watch_alive(self._on_alive)
        if self._sim_clock and spec.role in MEMBERS and name != REPLAYER:
            self.sim = SimMember(self)

    # -- liveliness
    def on_alive(self, fn: Callable[[str, bool], None]) -> None:
        """Also call `fn(service, up)` on every liveliness change (on the watcher's thread),
        starting with an `up` for each service alive now."""
        with self._alive_lock:
            self._alive_listeners.append(fn)
            for service in sorted(self._seen):
                fn(service, True)

    def _on_alive(self, service: str, up: bool) -> None:
        with self._alive_lock:
            (self._seen.add if up else self._seen.discard)(service)
            listeners = list(self._alive_listeners)
            if self._alive_events:
                self._inbox.put(Event("alive", Liveliness(service, up), now_us()))
        for fn in listeners:
            try:
                fn(service, up)
            except Exception:
                log.exception("liveliness listener failed")
        if service == self.name and self._follows:
            self._own_token(up)
        if service == REPLAYER and self._follows:
            if up:
                if self._gone_since is not None:
                    log.info("the replayer is back after %.1f s",
                             time.monotonic() - self._gone_since)
                self._gone_since = None
            else:
                self._gone_since = time.monotonic()
                log.warning("the replayer is gone; waiting %.1f s for it", self.upstream_timeout)
        self._inbox.wake()

    def _own_token(self, up: bool) -> None:
        """This node's own token went (it lost its router) or came back (the link is up)."""
        now = time.monotonic()
        if not up:
            self._cut_off_since = now
            log.warning("cut off from the router; waiting up to %.0f s for the link",
                        LINK_WAIT_S)
            return
        if self._cut_off_since is not None:
            log.info("the link to the router is back after %.1f s", now - self._cut_off_since)
        self._cut_off_since = None
        if self._gone_since is not None:  # not back with the link: gone from now on
            self._gone_since = now

    def upstream_lost(self) -> bool:
        """Whether this node's run has lost its replayer (see `_upstream_lost`)."""
        return self._upstream_lost()

    def _upstream_lost(self) -> bool:
        """The replayer has been gone for longer than `upstream_timeout` while this node's
        link was up, or the link has been down for longer than LINK_WAIT_S (then `lost`
        is set)."""
        since, cut = self._gone_since, self._cut_off_since
        if since is None or self.ended.is_set() or self.lost.is_set():
            return self.lost.is_set()
        now = time.monotonic()
        if cut is not None and now - cut > LINK_WAIT_S:
            log.warning("cut off from the router for %.1f s: ending", now - cut)
            self.lost.set()
        elif cut is None and now - since > self.upstream_timeout:
            log.warning("the replayer has been gone %.1f s without its end of stream: ending",
                        now - since)
            self.lost.set()
        return self.lost.is_set()

    # -- lifecycle
    def __enter__(self) -> Node:
        self._previous = {s: signal.signal(s, self._on_signal)
                          for s in (signal.SIGTERM, signal.SIGINT)}
        return self

    def __exit__(self, *exc: object) -> None:
        # the handlers go back last: a stop signal while the session closes (the launcher
        # stops every service once the report is written) only sets the flag, so a service
        # that was already ending exits with its own code rather than -SIGTERM
        try:
            self.bus.close()
            self.telemetry.close()
            self._inbox.end()
        finally:
            for s, h in self._previous.items():
                signal.signal(s, h)

    def _on_signal(self, signum: int, _frame: object) -> None:
        log.info("signal %d: stopping", signum)
        self.stop.set()
        self._inbox.wake()

    # -- topics
    def key(self, family: str, name: str = "*") -> str:
        """The key expression of `family` in this run (`name`: worker, method or service)."""
        attr = getattr(self.bus.topics, family)
        return attr(name) if callable(attr) else attr

    def subscribe(self, family: str, name: str = "*") -> None:
        """Deliver `family`'s valid messages (of `name`, for per-name families) to events().

        `control` delivers the control messages the node receives anyway; `alive` a
        :class:`Liveliness` per change, starting with an `up` per service alive now.
        """
        self.spec.check_subscribe(family)
        if family == "control":
            self._control_events = True
        elif family == "alive":
            with self._alive_lock:
                self._alive_events = True
                for service in sorted(self._seen):
                    self._inbox.put(Event("alive", Liveliness(service, True), now_us()))
        else:
            self._subs.append(self._feed(family, name))

    def _feed(self, family: str, name: str) -> Subscription:
        slot = family if CONTRACT[family].latest else None
        put = self._inbox.put
        sim = self.sim if family in COUNTED else None
        if sim is not None:
            sim.watch(family, name)

        def deliver(arrival: int, msg: Any) -> None:
            if sim is not None and sim.offer(family, label_of(family, msg), msg):
                return
            put(Event(family, msg, self._stamp(arrival)), slot)

        return self.bus.on(self.key(family, name), deliver, stamped=True)

    def _subscribe_control(self) -> None:
        def deliver(arrival: int, msg: Control) -> None:
            if msg.op == "shutdown":
                self.stop.set()
            elif msg.op == "end_of_stream" and msg.sender == REPLAYER:
                self.ended.set()
            if self._control_events:
                self._inbox.put(Event("control", msg, self._stamp(arrival)))
            else:
                self._inbox.wake()  # the loop checks for its end

        self.bus.on(self.key("control"), deliver, stamped=True)

    def _stamp(self, arrival: int) -> int:
        """A receive time: the bus's wall stamp, or on the simulated clock the virtual time
        (one time axis in everything a node records)."""
        return now_us() if self._sim_clock else arrival

    def record(self, family: str) -> None:
        """Deliver every sample of `family` to events() as it came, valid or not: a
        :class:`Raw` (a recorder keeps even malformed payloads)."""
        self.spec.check_subscribe(family)
        put = self._inbox.put
        sim = self.sim if family in COUNTED else None
        if sim is not None:
            sim.watch(family)

        def deliver(key: str, payload: bytes, arrival: int) -> None:
            # on the simulated clock a valid message waits for its round; a malformed one
            # (counted by no one) goes to the inbox at once
            if sim is not None and _valid(payload) and sim.offer(family, label(key),
                                                                 Raw(key, payload)):
                return
            put(Event(family, Raw(key, payload), self._stamp(arrival)))

        self._subs.append(self.bus.on_raw(self.key(family), deliver))

    def publisher(self, family: str, name: str | None = None) -> Sender:
        """The sender for `family` (per-name families need `name`)."""
        self.spec.check_publish(family)
        key = self.key(family, name) if name else self.key(family)
        if not self._sim_clock:
            return self.bus.publisher(key)
        # on the simulated clock every counted send is counted, and frames are reliable
        # too: a round has at most one frame in flight, and none may be lost
        sender = self.bus.publisher(key, reliable=True)
        return CountingSender(sender, label(key), self.sim_sent) if family in COUNTED else sender

    # -- the loop
    def events(self, drain_s: float = 0.0, idle_s: float = 0.2, *,
               done: Callable[[], bool] | None = None) -> Iterator[Event]:
        """Every event until stopped, or until `drain_s` after the replayer's end of stream
        (or after it was gone for longer than `upstream_timeout`); with `done`, as soon as
        it holds after that end and no event waits. On the simulated clock: the events of
        each round, until the last (shared/simclock/member.py), then as on the wall clock."""
        if self.sim is not None and not self.sim.finished:
            for family, message, at in self.sim.rounds():
                yield Event(family, message, at)
            return
        end_at: float | None = None
        inbox = self._inbox
        while not self.stop.is_set():
            if end_at is None and (self.ended.is_set() or self._upstream_lost()):
                end_at = time.monotonic() + drain_s
            if end_at is not None and not len(inbox) and (
                    time.monotonic() >= end_at or (done is not None and done())):
                return
            wait = idle_s if end_at is None else max(0.0, min(idle_s, end_at - time.monotonic()))
            try:
                ev = inbox.recv(wait)
            except BusClosed:
                return
            if ev is not None:
                yield ev

    def backlog(self) -> Iterator[Event]:
        """The events received and not yet taken, without waiting (after a stop)."""
        while True:
            try:
                ev = self._inbox.recv(0)
            except BusClosed:
                return
            if ev is None:
                return
            yield ev

    @property
    def overwritten(self) -> dict[str, int]:
        """Latest-wins messages replaced by newer ones before they were taken."""
        return dict(self._inbox.overwritten)

    def serve_clock(self) -> ClockServer:
        """Answer the clock queryable (the replayer's): its epochs and probe replies."""
        self.spec.check_publish("clock")
        return ClockServer(self.bus)

    def measure_clock_offset(self, on_done: Callable[[OffsetEstimate], None] | None = None
                             ) -> None:
        """Measure the clock offset to the replayer in the background (sets `clock`); on
        the simulated clock there is one clock, and the offset is 0 by construction."""
        if self._sim_clock:
            self.clock = OffsetEstimate(offset_us=0, delay_us=0, samples=0)
            if on_done is not None:
                on_done(self.clock)
            return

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

    def finish(self, counts: dict[str, int], reason: str = "") -> None:
        """Send this node's end of stream with its counts (and why it is not clean, if it
        is not) and let it leave."""
        self.publisher("control").put(
            Control(op="end_of_stream", sender=self.name, wall=now_us(), counts=counts,
                    reason=reason))
        time.sleep(FLUSH_S)


# what a service's run() opens its node with: Node, or a fake one in tests
# (tests/helpers/fake_node.py drives the loop with scripted events and no Zenoh)
NodeFactory = Callable[[NodeConfig, str, NodeSpec], Node]


def wait_for_services(node: Node, names: list[str], timeout: float) -> bool:
    """Wait until every service in `names` holds its liveliness token (False: stopped or
    timed out, the missing ones logged)."""
    if not names:
        return True
    watcher = node.alive
    if watcher is None:
        raise ContractError(f"{node.spec.role} watches no liveliness tokens (contract)")
    deadline = time.monotonic() + timeout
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


def _valid(payload: bytes) -> bool:
    try:
        decode(payload)
    except MessageError:
        return False
    return True


class CountingSender:
    """A sender that counts its messages into the node's per-stream counts (the simulated
    clock's `done` reports them)."""

    def __init__(self, sender: Sender, stream: str, counts: dict[str, int]) -> None:
        self._sender, self._stream, self._counts = sender, stream, counts
        self.key = sender.key

    def put(self, msg: Any) -> int:
        n = self._sender.put(msg)
        self._counts[self._stream] = self._counts.get(self._stream, 0) + 1
        return n

    def put_bytes(self, payload: bytes) -> None:
        self._sender.put_bytes(payload)
        self._counts[self._stream] = self._counts.get(self._stream, 0) + 1

    def __getattr__(self, name: str) -> Any:
        return getattr(self._sender, name)
