"""The replayer's side of the simulated clock: it owns virtual time and calls the rounds.

At virtual time V the replayer puts what is due (a sweep's frame and tick), then calls
round (V, 0) with `advance`: the counts of every stream so far (its own, and each
member's as its last `done` said). It waits for every member's `done`. If any member
sent something in that round, round (V, 1) follows at the same V (the answers to a tick
at V reach the scorer at V); otherwise V moves to the next event: the next sweep, or the
earliest `wake` a member asked for (a detector's result that is due then).

Members are the services the replayer waits for before playing (`--wait-for`), each of
which must say hello (a `done` for round -1) once it has subscribed. A member whose
liveliness token has vanished for longer than the upstream timeout (5 s: a token
that comes back sooner, a link lease missed on a loaded host, costs nothing), or that
does not answer a round within `LASP_SIM_TIMEOUT` seconds of wall time, is dropped
from the barrier and marked gone: the run goes on without it, and the replayer's end of
stream says who was dropped and why (the run is then partial, shared/scoring/outcome.py).
No member can hang the run.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import TYPE_CHECKING

from ..clock import virtual_clock
from ..messages import Advance, Done

if TYPE_CHECKING:
    from ..node import Node

log = logging.getLogger("lasp.simclock")

POLL_S = 0.2
DRAIN_S = 1.0  # virtual seconds of members' wakes still run after the last sweep


def conductor(node: Node, clock: str, timeout_s: float, members: list[str]) -> Conductor | None:
    """The replayer's conductor on the simulated clock (None on the wall clock); a member's
    token may be gone for the node's upstream timeout before it is dropped."""
    if clock != "sim":
        return None
    return Conductor(node, timeout_s, members, link_grace_s=node.upstream_timeout)


class Conductor:
    """Calls the rounds of a simulated run and keeps who is in the barrier.

    The replayer's loop needs three calls: :meth:`arrive` where the wall clock sleeps
    until a sweep is due (the first call waits for the members' hellos; each settles the
    rounds of what was put before), and :meth:`summary` before its end of stream (which
    runs the last rounds first)."""

    def __init__(self, node: Node, timeout_s: float, members: list[str],
                 link_grace_s: float = 5.0) -> None:
        clock = virtual_clock()
        if clock is None:
            raise RuntimeError("the conductor needs the virtual clock (LASP_CLOCK=sim)")
        self.node, self.clock, self.timeout_s = node, clock, timeout_s
        self._cond = threading.Condition()
        self.members: list[str] = sorted(set(members))
        self.started = False
        self.gone: dict[str, str] = {}  # member -> why it was dropped
        # A token can vanish for a moment and come back (a link lease missed on a loaded
        # host, a router restart): a member is dropped once its token has been gone this
        # long (the wall clock's --upstream-timeout rule), not at once.
        self.link_grace_s = link_grace_s
        self._vanished: dict[str, tuple[float, int]] = {}  # member -> (monotonic s, V)
        self._hello: set[str] = set()
        self._round: tuple[int, int] | None = None
        self._answers: dict[str, Done] = {}
        self.counts: dict[str, int] = {}  # stream -> messages sent so far
        self.wakes: dict[str, int] = {}  # member -> virtual time it next has work due
        self.at, self.k, self.rounds = clock.now_us(), 0, 0
        self.over = False  # the last round is done: members leaving are not dropped
        self._advance = node.publisher("advance")
        node.bus.on(node.key("done"), self._on_done)
        node.on_alive(self._on_alive)

    # -- what the bus tells us
    def _on_done(self, msg: Done) -> None:
        with self._cond:
            if msg.k == -1:
                self._hello.add(msg.sender)
            elif self._round == (msg.at, msg.k) and msg.sender in self._live():
                self._answers[msg.sender] = msg
            self._cond.notify_all()

    def _on_alive(self, service: str, up: bool) -> None:
        if self.over:
            return
        with self._cond:
            if up:
                self._vanished.pop(service, None)
            elif service in self.members and service not in self.gone:
                self._vanished.setdefault(service, (time.monotonic(), self.at))
            self._cond.notify_all()

    def _drop_vanished(self) -> None:
        """Drop the members whose token has been gone longer than the grace."""
        now = time.monotonic()
        for m, (since, at) in sorted(self._vanished.items()):
            if m not in self.gone and now - since > self.link_grace_s:
                self._drop(m, f"its liveliness token vanished at V={at}")

    def _live(self) -> list[str]:
        return [m for m in self.members if m not in self.gone]

    def _drop(self, member: str, why: str) -> None:
        log.warning("barrier: %s dropped (%s)", member, why)
        self.gone[member] = why
        self.wakes.pop(member, None)

    # -- the run
    def start(self) -> None:
        """Wait for every member's hello (at most the timeout); who does not say it, or has
        no token, is dropped before round 0."""
        self.started = True
        deadline = time.monotonic() + self.timeout_s
        with self._cond:
            while missing := [m for m in self._live() if m not in self._hello]:
                alive = self.node.alive.alive if self.node.alive is not None else frozenset()
                for m in missing:
                    if m not in alive:
                        self._drop(m, "no liveliness token before the first round")
                if time.monotonic() > deadline:
                    for m in missing:
                        self._drop(m, f"no hello within {self.timeout_s:g} s")
                    break
                self._drop_vanished()
                self._check_stop()
                self._cond.wait(POLL_S)
        log.info("barrier of %d: %s", len(self._live()), ", ".join(self._live()))

    def _check_stop(self) -> None:
        if self.node.stop.is_set():
            raise KeyboardInterrupt

    def arrive(self, at: int) -> int:
        """Settle what was put at the current time, run every round due before virtual time
        `at`, then make it the time (the replayer puts what is due at `at` next). Returns how
        late the replayer is on the virtual clock: 0."""
        if not self.started:
            self.start()
        self.settle_puts()
        while (w := self.next_wake()) is not None and w < at:
            self._move(w)
            self.settle()
        self._move(at)
        return 0

    def _move(self, at: int) -> None:
        if at > self.at:
            self.at, self.k = at, 0
        self.clock.set(self.at)

    def settle(self) -> None:
        """Rounds at the current time until one in which nobody sent anything."""
        while self.round():
            pass

    def settle_puts(self) -> None:
        """The rounds of what the replayer itself put at the current time, if anything."""
        if any(n > self.counts.get(s, 0) for s, n in self.node.sim_sent.items()):
            self.settle()

    def finish(self) -> None:
        """After the last sweep: the wakes within DRAIN_S, then the last round (members
        end their runs after it)."""
        self.settle_puts()
        horizon = self.at + int(DRAIN_S * 1e6)
        while (w := self.next_wake()) is not None and w <= horizon:
            self._move(w)
            self.settle()
        self.round(end=True)
        self.over = True

    def next_wake(self) -> int | None:
        return min(self.wakes.values()) if self.wakes else None

    def round(self, end: bool = False) -> bool:
        """Call round (at, k) and wait for its answers; True if any member sent anything."""
        self.counts.update(self.node.sim_sent)
        at, k = self.at, self.k
        with self._cond:
            self._round, self._answers = (at, k), {}
        self._advance.put(Advance(at=at, k=k, counts=dict(self.counts), end=end))
        deadline = time.monotonic() + self.timeout_s
        with self._cond:
            while waiting := [m for m in self._live() if m not in self._answers]:
                if time.monotonic() > deadline:
                    for m in waiting:
                        self._drop(m, f"no answer within {self.timeout_s:g} s to round "
                                   f"(V={at}, k={k})")
                    break
                self._drop_vanished()
                self._check_stop()
                self._cond.wait(POLL_S)
            answers = dict(self._answers)
            self._round = None
        sent = False
        for name in sorted(answers):
            done = answers[name]
            for stream, n in done.sent.items():
                if n > self.counts.get(stream, 0):
                    self.counts[stream], sent = n, True
            if done.wake > at:
                self.wakes[name] = done.wake
            else:
                self.wakes.pop(name, None)
        self.k += 1
        self.rounds += 1
        return sent

    def summary(self, counts: dict[str, int]) -> tuple[dict[str, int], str]:
        """The replayer's end-of-stream counts with the barrier's, and who was dropped and
        why; first the last rounds, unless the run was stopped."""
        if self.started and not self.over and not self.node.stop.is_set():
            try:
                self.finish()
            except KeyboardInterrupt:  # stopped meanwhile: the members end on the end of stream
                log.info("stopped during the last rounds")
        barrier = {"sim_rounds": self.rounds, "sim_members": len(self.members),
                   "sim_dropped": len(self.gone)}
        why = "; ".join(f"{m}: {w}" for m, w in sorted(self.gone.items()))
        return counts | barrier, (f"barrier dropped {why}" if why else "")[:256]
