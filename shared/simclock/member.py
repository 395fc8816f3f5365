"""A node's side of the simulated clock's barrier (detector, compensators, scorer).

The node's subscriptions hand every counted message (frames, ticks, detections,
stream answers) to :meth:`SimMember.offer` instead of the node's inbox. For each
round (v, k) the replayer calls with `advance`, :meth:`SimMember.rounds` (behind
`Node.events()`)

1. sets this process's virtual clock to v;
2. waits until it holds the round's messages: per stream it subscribes to, the first
   `counts[stream]` messages (a stream whose producer's token has been gone longer
   than the upstream timeout is not waited for);
3. yields exactly those, in the canonical order (shared/simclock/streams.py), each
   stamped as received at v, then whatever else waits in the node's inbox (control,
   liveliness, malformed samples), also at v;
4. runs the round hooks (the detector's: publish a result that is due, take the newest
   frame) and answers `done` with what this node has sent per stream and when it next has
   something due.

The service's own loop (`for ev in node.events()`) is unchanged: the code after a
`yield` runs only when the service asks for the next event, so by the time `done` goes
out the service has handled the round and published its answers. What a round takes is
fixed by the counts, never by timing, so every run hands every service the same
messages in the same order at the same virtual times.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol

from ..clock import virtual_clock
from ..messages import Advance, Done
from ..messages.sim import NO_WAKE
from .streams import matches, order_key, producer_of

log = logging.getLogger("lasp.simclock")

HELLO_EVERY_S = 0.5  # a member repeats its hello until the first round comes
POLL_S = 0.2  # how often a waiting member looks at its stop conditions
# How long a member waits for a round's messages whose producer is still alive: past
# it the round goes on with what came (logged). The replayer's own timeout
# (LASP_SIM_TIMEOUT) drops a member that does not answer; this keeps a member from
# waiting forever on a message lost with a producer that died after saying it sent it.
MESSAGE_WAIT_S = 60.0


class MemberNode(Protocol):
    """What a member uses of its node (shared/node.py `Node`, which imports this module)."""

    name: str
    upstream_timeout: float  # how long a token may be gone before its owner counts as gone
    stop: threading.Event
    ended: threading.Event
    alive: Any  # the liveliness watcher: `.alive`, the services holding a token
    bus: Any
    sim_sent: dict[str, int]

    def key(self, family: str, name: str = "*") -> str: ...
    def publisher(self, family: str, name: str | None = None) -> Any: ...
    def upstream_lost(self) -> bool: ...
    def backlog(self) -> Iterable[Any]: ...


class SimMember:
    """The barrier state of one node: counted messages by stream, rounds, hooks."""

    def __init__(self, node: MemberNode) -> None:
        self.node = node
        self.name = node.name
        self._cond = threading.Condition()
        self._queues: dict[str, deque[tuple[str, Any]]] = {}  # stream -> (family, msg)
        self._received: dict[str, int] = {}  # stream -> messages received
        self._taken: dict[str, int] = {}  # stream -> messages handed to the service
        self._advances: deque[Advance] = deque()
        self._patterns: list[tuple[str, str]] = []  # (family, name or *) subscribed to
        self._hooks: list[Callable[[int], int | None]] = []
        self.finished = False  # the last round is over: messages go to the inbox again
        self.answered = 0  # rounds answered
        self.short_rounds = 0  # rounds that went on without every counted message
        self._missing_since: dict[str, float] = {}  # producer -> token not seen since
        self._done = node.publisher("done", node.name)
        node.bus.on(node.key("advance"), self._on_advance)

    # -- wiring (the node calls these)
    def watch(self, family: str, name: str = "*") -> None:
        """The node subscribed to `family` (of `name`): its streams count for this member."""
        self._patterns.append((family, name))

    def on_round(self, hook: Callable[[int], int | None]) -> None:
        """Call `hook(v)` at the end of every round, after the service handled the round's
        messages; it returns the virtual time it next has something due, or None."""
        self._hooks.append(hook)

    def offer(self, family: str, label: str, message: Any) -> bool:
        """Keep a counted message for its round (False once the barrier is over: the
        node's inbox takes it then)."""
        with self._cond:
            if self.finished:
                return False
            self._queues.setdefault(label, deque()).append((family, message))
            self._received[label] = self._received.get(label, 0) + 1
            self._cond.notify_all()
        return True

    def _on_advance(self, msg: Advance) -> None:
        with self._cond:
            self._advances.append(msg)
            self._cond.notify_all()

    # -- the loop
    def rounds(self) -> Iterator[tuple[str, Any, int]]:
        """The node's events round by round as (family, message, receive time), until the
        last round (or a stop, or the replayer lost or ended without one)."""
        clock = virtual_clock()
        assert clock is not None, "a simulated node runs on a virtual clock"
        self._hello_at = 0.0
        while True:
            adv = self._next_advance()
            if adv is None:
                self._finish()
                return
            clock.set(adv.at)
            self._await(adv.counts)
            for family, message in self._take(adv.counts):
                yield family, message, adv.at
            for ev in list(self.node.backlog()):  # control, liveliness, malformed samples
                yield ev.family, ev.message, adv.at
            wake = self._run_hooks(adv.at)
            if adv.end:  # what came beyond the counts (nothing, unless a member misbehaved)
                for family, message in self._finish():
                    yield family, message, adv.at
            self.answered += 1
            self._done.put(Done(sender=self.name, at=adv.at, k=adv.k,
                                sent=dict(self.node.sim_sent), wake=wake))
            if adv.end:
                return

    def _next_advance(self) -> Advance | None:
        """The next round's call; None on a stop, or when the replayer is lost or has sent
        its end of stream with no round left."""
        node = self.node
        with self._cond:
            while not self._advances:
                if node.stop.is_set() or node.ended.is_set() or node.upstream_lost():
                    return None
                if self.answered == 0 and time.monotonic() >= self._hello_at:
                    self._hello_at = time.monotonic() + HELLO_EVERY_S
                    self._done.put(Done(sender=self.name, at=0, k=-1))
                self._cond.wait(POLL_S)
            return self._advances.popleft()

    def _wanted(self, label: str) -> bool:
        return any(matches(label, f, n) for f, n in self._patterns)

    def _await(self, counts: dict[str, int]) -> None:
        """Wait until the round's messages are here (of live producers only, and at most
        MESSAGE_WAIT_S)."""
        deadline = time.monotonic() + MESSAGE_WAIT_S
        with self._cond:
            while True:
                missing = [s for s, n in counts.items()
                           if self._wanted(s) and self._received.get(s, 0) < n]
                if not missing or self.node.stop.is_set():
                    return
                if all(self._gone(producer_of(s)) for s in missing):
                    log.warning("round goes on without %s: producer gone", ", ".join(missing))
                    self.short_rounds += 1
                    return
                if time.monotonic() > deadline:
                    log.warning("round goes on without %s after %.0f s", ", ".join(missing),
                                MESSAGE_WAIT_S)
                    self.short_rounds += 1
                    return
                self._cond.wait(POLL_S)

    def _gone(self, producer: str) -> bool:
        """Whether `producer`'s token has been gone longer than the upstream timeout (a
        token that flickers on a loaded host is waited for, as on the wall clock)."""
        alive = self.node.alive.alive if self.node.alive is not None else frozenset()
        if producer in alive:
            self._missing_since.pop(producer, None)
            return False
        since = self._missing_since.setdefault(producer, time.monotonic())
        return time.monotonic() - since > self.node.upstream_timeout

    def _take(self, counts: dict[str, int]) -> list[tuple[str, Any]]:
        """This round's messages (up to the counts, per stream), in canonical order."""
        batch = []
        with self._cond:
            for label, queue in self._queues.items():
                n, pos = counts.get(label, 0), self._taken.get(label, 0)
                while queue and pos < n:
                    family, message = queue.popleft()
                    batch.append((order_key(family, label, pos), family, message))
                    pos += 1
                self._taken[label] = pos
        batch.sort(key=lambda x: x[0])
        return [(family, message) for _, family, message in batch]

    def _finish(self) -> list[tuple[str, Any]]:
        """End the barrier: what is still held comes out (canonical order), and the node's
        inbox takes every later message."""
        with self._cond:
            self.finished = True
            rest = [(order_key(family, label, self._taken.get(label, 0) + i), family, m)
                    for label, queue in self._queues.items()
                    for i, (family, m) in enumerate(queue)]
            self._queues.clear()
        rest.sort(key=lambda x: x[0])
        return [(family, m) for _, family, m in rest]

    def _run_hooks(self, at: int) -> int:
        wakes = [w for hook in self._hooks if (w := hook(at)) is not None and w > at]
        return min(wakes) if wakes else NO_WAKE
