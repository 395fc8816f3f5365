"""A fake node: drives a service's `run()` loop with scripted events, no Zenoh.

As dora's `MockNode` does for a dora node, :class:`FakeNet` stands in for the bus and
the rest of the run. A test scripts what the node receives (:class:`Event`s, the
replayer's :data:`END` of stream, a :data:`STOP`) and passes ``net.node`` as the
service's ``node_class``; the service's own loop then runs exactly as under
`lasp serve`, and everything it publishes is captured, encoded to the wire and
decoded back (so a message the wire would refuse fails the test), with its key.

The fake keeps the node's contract: a service may only subscribe to and publish the
families its spec declares (shared/contract.py), an event is delivered only for a
family the service subscribed to (or records), and `events()` ends as the real one
does: at a stop, or once the replayer's end of stream has come (at once with no
drain; with a drain, after the events scripted behind the end).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

from lasp.shared.clock import Epoch, OffsetEstimate, now_us
from lasp.shared.contract import NodeSpec
from lasp.shared.messages import Control, decode, encode
from lasp.shared.node import Event, NodeConfig, Raw, node_spec
from lasp.shared.telemetry import Telemetry
from lasp.shared.topics import Topics

PER_NAME = {"detections": "worker", "stream": "method"}  # families keyed by a name
END = "end_of_stream"  # script step: the replayer's end of stream arrives
STOP = "stop"  # script step: the node is told to stop (a signal, a shutdown control)


@dataclass(frozen=True)
class Published:
    """One message a node put: who, on which key and family, decoded from its bytes."""

    sender: str
    family: str
    key: str
    payload: bytes
    message: Any


class FakeSender:
    """The node's publisher on one key: encodes as the real one does, and captures."""

    def __init__(self, net: FakeNet, sender: str, family: str, key: str) -> None:
        self._net, self._sender, self.family, self.key = net, sender, family, key

    def put(self, msg: Any) -> int:
        payload = encode(msg)
        self.put_bytes(payload)
        return len(payload)

    def put_bytes(self, payload: bytes) -> None:
        self._net.published.append(
            Published(self._sender, self.family, self.key, payload, decode(payload)))


class FakeClock:
    """The replayer's clock queryable: keeps the epochs it was given."""

    def __init__(self) -> None:
        self.epochs: list[Epoch] = []

    def set_epoch(self, epoch: Epoch) -> None:
        self.epochs.append(epoch)

    def close(self) -> None:
        pass


class FakeAlive:
    """The liveliness watcher: the services the script says are up."""

    def __init__(self, alive: Iterable[str]) -> None:
        self.alive = frozenset(alive)

    def wait(self, service: str, alive: bool = True, timeout: float | None = None) -> bool:
        return (service in self.alive) == alive


class FakeNode:
    """What a service sees of :class:`lasp.shared.node.Node`, over a :class:`FakeNet`."""

    def __init__(self, net: FakeNet, config: NodeConfig, name: str, spec: NodeSpec) -> None:
        self.net, self.config, self.name, self.run = net, config, name, config.run
        self.spec = node_spec(spec.role, spec.subscribes, spec.publishes)
        self.topics = Topics(config.run)
        self.stop, self.ended, self.lost = threading.Event(), threading.Event(), threading.Event()
        self.alive = FakeAlive(net.alive) if "alive" in self.spec.subscribes else None
        self.telemetry = Telemetry(name, port=None)
        self.clock: OffsetEstimate | None = None
        self.overwritten: dict[str, int] = {}
        self.subscribed: dict[str, str] = {}  # family -> name (worker, method or *)
        self.recorded: set[str] = set()
        self.clock_server: FakeClock | None = None
        self.finished: dict[str, int] | None = None
        net.nodes.append(self)

    def __enter__(self) -> FakeNode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.telemetry.close()

    # -- topics
    def key(self, family: str, name: str = "*") -> str:
        attr = getattr(self.topics, family)
        return attr(name) if callable(attr) else attr

    def subscribe(self, family: str, name: str = "*") -> None:
        self.spec.check_subscribe(family)
        self.subscribed[family] = name

    def record(self, family: str) -> None:
        self.spec.check_subscribe(family)
        self.recorded.add(family)

    def publisher(self, family: str, name: str | None = None) -> FakeSender:
        self.spec.check_publish(family)
        return FakeSender(self.net, self.name, family,
                          self.key(family, name) if name else self.key(family))

    def on_alive(self, fn: Callable[[str, bool], None]) -> None:
        for service in sorted(self.net.alive):
            fn(service, True)

    def serve_clock(self) -> FakeClock:
        self.spec.check_publish("clock")
        self.clock_server = FakeClock()
        return self.clock_server

    def measure_clock_offset(self, on_done: Callable[[OffsetEstimate], None] | None = None
                             ) -> None:
        """No replayer to probe: no offset (the node's own answer when a probe fails)."""

    # -- the loop
    def _wanted(self, ev: Event) -> bool:
        if ev.family in self.recorded:
            return isinstance(ev.message, Raw)
        if ev.family not in self.subscribed or isinstance(ev.message, Raw):
            return False
        want = self.subscribed[ev.family]
        if want == "*" or ev.family not in PER_NAME:
            return True
        return getattr(ev.message, PER_NAME[ev.family]) == want

    def events(self, drain_s: float = 0.0, idle_s: float = 0.2, *,
               done: Callable[[], bool] | None = None) -> Iterator[Event]:
        script = self.net.script
        while script and not self.stop.is_set():
            if self.ended.is_set() and (drain_s == 0 or (done is not None and done())):
                return
            step = script.pop(0)
            if step == END:
                self.ended.set()
            elif step == STOP:
                self.stop.set()
            elif callable(step):
                step(self)
            elif self._wanted(step):
                yield step

    def backlog(self) -> Iterator[Event]:
        while self.net.script:
            step = self.net.script.pop(0)
            if isinstance(step, Event) and self._wanted(step):
                yield step

    def finish(self, counts: dict[str, int], reason: str = "") -> None:
        self.finished = counts
        self.publisher("control").put(
            Control(op="end_of_stream", sender=self.name, wall=now_us(), counts=counts,
                    reason=reason))


@dataclass
class FakeNet:
    """The scripted rest of the run: what nodes receive, in order; what they publish."""

    script: list[Any] = field(default_factory=list)  # Event | END | STOP | fn(node)
    alive: frozenset[str] = frozenset()  # services holding a liveliness token
    published: list[Published] = field(default_factory=list)
    nodes: list[FakeNode] = field(default_factory=list)

    def node(self, config: NodeConfig, name: str, spec: NodeSpec) -> FakeNode:
        """The `node_class` a service's run() takes."""
        return FakeNode(self, config, name, spec)

    def sent(self, family: str) -> list[Any]:
        """The messages put on `family`, decoded, in order."""
        return [p.message for p in self.published if p.family == family]


def event(family: str, message: Any, arrival_us: int = 0) -> Event:
    """A message a subscriber receives (valid: it is encoded and decoded on the way)."""
    return Event(family, decode(encode(message)), arrival_us)


def raw(family: str, key: str, payload: bytes, arrival_us: int = 0) -> Event:
    """A sample a recorder receives as it came: valid or not."""
    return Event(family, Raw(key, payload), arrival_us)
