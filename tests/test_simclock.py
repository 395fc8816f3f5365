"""The simulated clock's barrier, both sides, without processes: a member's rounds
(exactly the counted messages, in the canonical order, at virtual time V) and the
replayer's conductor (rounds repeat while members send, V moves to the next wake, a
member that vanishes or stops answering is dropped, never waited for forever)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from helpers.messages import T, W

from lasp.shared.boxes import Boxes
from lasp.shared.clock import VirtualClock, now_us, use_virtual_clock, virtual_clock
from lasp.shared.messages import Advance, Detections, Done, Tick
from lasp.shared.node import Event
from lasp.shared.simclock.conductor import Conductor
from lasp.shared.simclock.member import SimMember

V = W  # a virtual time


@pytest.fixture(autouse=True)
def _virtual_clock() -> Iterator[VirtualClock]:
    before = virtual_clock()
    clock = VirtualClock(V - 1_000_000)
    use_virtual_clock(clock)
    yield clock
    use_virtual_clock(before)


class _Pub:
    def __init__(self, sink: Callable[[Any], None]) -> None:
        self.sink = sink

    def put(self, msg: Any) -> int:
        self.sink(msg)
        return 0


class _Alive:
    def __init__(self, names: set[str]) -> None:
        self.alive = set(names)


class _Bus:
    def __init__(self) -> None:
        self.handlers: dict[str, Callable[[Any], None]] = {}

    def on(self, key: str, fn: Callable[[Any], None]) -> None:
        self.handlers[key] = fn


class FakeNode:
    """What SimMember and Conductor use of a Node; `sent` collects what they publish."""

    def __init__(self, name: str, alive: set[str] | None = None,
                 on_put: Callable[[Any], None] | None = None) -> None:
        self.name = name
        self.upstream_timeout = 0.3  # a token gone this long: its owner is gone
        self.sent: list[Any] = []
        self.bus = _Bus()
        self.stop, self.ended = threading.Event(), threading.Event()
        self.alive = _Alive(alive or set())
        self.sim_sent: dict[str, int] = {}
        self.alive_listeners: list[Callable[[str, bool], None]] = []
        self._on_put = on_put

    def key(self, family: str, name: str = "*") -> str:
        return f"lasp/r/{family}" if family == "advance" else f"lasp/r/{family}/{name}"

    def publisher(self, family: str, name: str | None = None) -> _Pub:
        def sink(msg: Any) -> None:
            self.sent.append(msg)
            if self._on_put is not None:
                self._on_put(msg)
        return _Pub(sink)

    def upstream_lost(self) -> bool:
        return False

    def backlog(self) -> Iterator[Any]:
        return iter(())

    def on_alive(self, fn: Callable[[str, bool], None]) -> None:
        self.alive_listeners.append(fn)


def _tick(i: int) -> Tick:
    return Tick(scene="s", index=i, t=T + i, wall=V)


def _det(worker: str, seq: int) -> Detections:
    return Detections(worker=worker, seq=seq, detector="test", scene="s", index=seq, t0=T,
                      w_frame=V, w_recv=V, w_start=V, w_end=V, boxes=Boxes.empty())


def _member(alive: set[str] | None = None) -> tuple[SimMember, FakeNode]:
    node = FakeNode("compensator-x", alive or {"replayer", "w0", "w1"})
    member = SimMember(node)  # type: ignore[arg-type]
    member.watch("ticks")
    member.watch("detections")
    node.events = []  # type: ignore[attr-defined]

    def consume() -> None:  # the service's loop: takes every event the member yields
        for family, message, at in member.rounds():
            node.events.append(Event(family, message, at))  # type: ignore[attr-defined]

    threading.Thread(target=consume, daemon=True).start()
    return member, node


def _dones(node: FakeNode) -> int:
    return sum(isinstance(m, Done) and m.k >= 0 for m in node.sent)


def _round(member: SimMember, node: FakeNode, adv: Advance, timeout: float = 5.0) -> list:
    """Call one round; the events the service got in it (once the member said done)."""
    before, seen = _dones(node), len(node.events)  # type: ignore[attr-defined]
    node.bus.handlers["lasp/r/advance"](adv)
    deadline = time.monotonic() + timeout
    while _dones(node) == before:
        assert time.monotonic() < deadline, "the round never ended"
        time.sleep(0.01)
    return node.events[seen:]  # type: ignore[attr-defined]


def _describe(events: list) -> list[tuple[str, str, int, int]]:
    return [(e.family, getattr(e.message, "worker", ""), getattr(e.message, "index", -1),
             e.arrival_us) for e in events]


ARRIVALS = {
    "ticks first": [("ticks", "ticks", 0), ("detections", "detections/w1", 0),
                    ("ticks", "ticks", 1), ("detections", "detections/w0", 0)],
    "detections first": [("detections", "detections/w0", 0), ("ticks", "ticks", 1),
                         ("detections", "detections/w1", 0), ("ticks", "ticks", 0)],
}


def _offer(member: SimMember, arrivals: list[tuple[str, str, int]]) -> None:
    # one publisher's stream keeps its order on the wire: tick 0 always precedes tick 1
    ticks = iter([_tick(0), _tick(1)])
    for family, label, seq in arrivals:
        msg = next(ticks) if family == "ticks" else _det(label.split("/")[1], seq)
        member.offer(family, label, msg)


@pytest.mark.parametrize("order", sorted(ARRIVALS))
def test_a_round_takes_exactly_the_counted_messages_in_the_canonical_order(order: str) -> None:
    """However the streams interleave on arrival, round 0 hands the service tick 0, then
    w0's and w1's detections (family, then stream), all at V, and holds tick 1 (beyond the
    counts) for the next round. Kills: no sort (arrival order), taking beyond the counts,
    the bus's arrival time instead of V."""
    member, node = _member()
    _offer(member, ARRIVALS[order])
    counts = {"ticks": 1, "detections/w0": 1, "detections/w1": 1}
    got = _round(member, node, Advance(at=V, k=0, counts=counts))
    assert _describe(got) == [("ticks", "", 0, V), ("detections", "w0", 0, V),
                              ("detections", "w1", 0, V)]
    assert now_us() == V  # the node's clock is the round's time
    got = _round(member, node, Advance(at=V, k=1, counts={**counts, "ticks": 2}))
    assert _describe(got) == [("ticks", "", 1, V)]


def test_done_reports_what_was_sent_and_the_next_wake() -> None:
    """Kills: a done without the node's counts, a wake not passed on."""
    member, node = _member()
    member.on_round(lambda at: at + 555)
    member.on_round(lambda at: None)
    node.sim_sent["stream/x"] = 4
    _round(member, node, Advance(at=V, k=3))
    done = [m for m in node.sent if isinstance(m, Done) and m.k >= 0][-1]
    assert (done.sender, done.at, done.k, done.sent, done.wake) == (
        "compensator-x", V, 3, {"stream/x": 4}, V + 555)


def test_a_member_waits_for_counted_messages_but_not_for_a_gone_producer() -> None:
    """A round waits for a counted message still on its way; a stream whose producer's
    token has been gone past the upstream timeout (0.3 s here) is not waited for (kills: no
    wait, which hands out an empty round; no producer check, which waits the full minute;
    no grace, which gives up at once)."""
    member, node = _member(alive={"replayer", "w0"})
    late = threading.Timer(0.3, lambda: member.offer("ticks", "ticks", _tick(0)))
    late.start()
    t0 = time.monotonic()
    got = _round(member, node, Advance(at=V, k=0, counts={"ticks": 1}))
    assert [e.family for e in got] == ["ticks"] and time.monotonic() - t0 >= 0.25
    t0 = time.monotonic()  # w9 is counted, never received, and not alive
    got = _round(member, node, Advance(at=V + 1, k=0, counts={"detections/w9": 1, "ticks": 1}),
                 timeout=5.0)
    assert got == [] and member.short_rounds == 1 and 0.3 <= time.monotonic() - t0 < 2.0


def test_the_last_round_ends_the_member_and_later_messages_go_to_the_inbox() -> None:
    member, node = _member()
    _round(member, node, Advance(at=V, k=0, end=True))
    assert member.finished
    assert not member.offer("ticks", "ticks", _tick(0))  # the node's inbox takes it now


# -- the conductor ------------------------------------------------------------------------


class Members:
    """Scripted members answering each round: `sends[name]` is called with (at, k) and
    returns the member's new sends {stream: n} and its wake (None: no wake)."""

    def __init__(self, script: dict[str, Callable[[int, int], tuple[dict, int | None]]],
                 members: list[str] | None = None) -> None:
        self.script = script
        self.totals: dict[str, dict[str, int]] = {n: {} for n in script}
        self.node = FakeNode("replayer", alive=set(script), on_put=self._answer)
        self.conductor = Conductor(self.node, 0.4,  # type: ignore[arg-type]
                                   members or sorted(script), link_grace_s=0.5)
        self.calls: list[tuple[int, int, dict, bool]] = []

    def _answer(self, adv: Any) -> None:
        if not isinstance(adv, Advance):
            return
        self.calls.append((adv.at, adv.k, dict(adv.counts), adv.end))
        for name, fn in self.script.items():
            got = fn(adv.at, adv.k)
            if got is None:
                continue  # no answer
            new, wake = got
            for stream, n in new.items():
                self.totals[name][stream] = self.totals[name].get(stream, 0) + n
            self.node.bus.handlers["lasp/r/done/*"](Done(
                sender=name, at=adv.at, k=adv.k, sent=dict(self.totals[name]),
                wake=-1 if wake is None else wake))

    def start(self) -> None:
        for name in self.script:
            self.node.bus.handlers["lasp/r/done/*"](Done(sender=name, at=0, k=-1))
        self.conductor.start()


def test_rounds_repeat_while_members_send_and_time_moves_to_the_earliest_wake() -> None:
    """At V the compensator answers the tick (round 0), so round 1 follows at V with its
    answer counted; nobody sends in round 1, so V moves on: first to the detector's wake
    (V + 100), then to the next sweep. Kills: one round per time (the scorer would never
    be called for the answers), wakes ignored, counts not carried into the next round."""
    def comp(at: int, k: int) -> tuple[dict, None]:
        return ({"stream/x": 1} if k == 0 and at in (V, V + 1000) else {}), None

    def det(at: int, k: int) -> tuple[dict, int | None]:
        if at == V:
            return {}, V + 100
        return ({"detections/d": 1} if at == V + 100 and k == 0 else {}), None

    m = Members({"compensator-x": comp, "detector-0": det, "scorer": lambda at, k: ({}, None)})
    m.start()
    c = m.conductor
    c.arrive(V)
    m.node.sim_sent.update({"ticks": 1, "frames": 1})  # the replayer puts the sweep at V
    c.arrive(V + 1000)  # settles V first
    assert [(at, k) for at, k, _, _ in m.calls] == [(V, 0), (V, 1), (V + 100, 0), (V + 100, 1)]
    assert m.calls[1][2] == {"ticks": 1, "frames": 1, "stream/x": 1}
    assert m.calls[3][2]["detections/d"] == 1
    assert now_us() == V + 1000 and c.next_wake() is None
    assert c.summary({"frames": 1}) == (
        {"frames": 1, "sim_rounds": 5, "sim_members": 3, "sim_dropped": 0}, "")
    assert m.calls[-1][3] is True and c.over  # the summary ran the last round first


def test_a_member_that_stops_answering_is_dropped_after_the_timeout() -> None:
    """Kills: waiting without a deadline (the run would hang)."""
    m = Members({"scorer": lambda at, k: ({}, None), "compensator-x": lambda at, k: None})
    m.start()
    th = threading.Thread(target=m.conductor.round, daemon=True)
    t0 = time.monotonic()
    th.start()
    th.join(5)
    assert not th.is_alive(), "the barrier hung on a member that does not answer"
    assert time.monotonic() - t0 >= 0.35
    m.conductor.over = True  # no last rounds here: only who was dropped
    counts, why = m.conductor.summary({})
    assert counts["sim_dropped"] == 1 and "compensator-x: no answer within 0.4 s" in why
    m.conductor.round()  # the next round does not wait for it
    assert m.conductor.gone.keys() == {"compensator-x"}


def test_a_member_whose_token_vanishes_is_dropped_after_the_grace_not_the_timeout() -> None:
    """With a timeout of a minute, a dead member (its token gone past the 0.5 s grace) does
    not hold the round; a token that flickers and comes back within the grace costs its
    member nothing. Kills: ignoring liveliness (the round waits the whole timeout),
    dropping at the first flicker (the run would lose a member on a loaded host)."""
    m = Members({"scorer": lambda at, k: ({}, None), "detector-0": lambda at, k: None,
                 "compensator-x": lambda at, k: ({}, None)})
    m.conductor.timeout_s = 60.0
    m.start()
    for fn in m.node.alive_listeners:  # a flicker: gone and back within the grace
        fn("compensator-x", False)
        fn("compensator-x", True)
    th = threading.Thread(target=m.conductor.round, daemon=True)
    t0 = time.monotonic()
    th.start()
    time.sleep(0.2)
    for fn in m.node.alive_listeners:
        fn("detector-0", False)
    th.join(5)
    assert not th.is_alive(), "the barrier waited for a member whose token vanished"
    assert 0.6 <= time.monotonic() - t0 < 5
    assert m.conductor.gone.keys() == {"detector-0"}
    assert "liveliness token vanished" in m.conductor.gone["detector-0"]


def test_a_member_without_hello_is_dropped_before_the_first_round() -> None:
    m = Members({"scorer": lambda at, k: ({}, None)}, members=["scorer", "compensator-y"])
    m.node.bus.handlers["lasp/r/done/*"](Done(sender="scorer", at=0, k=-1))
    m.node.alive.alive.add("compensator-y")
    m.conductor.arrive(V)  # the first arrival waits for the hellos
    assert m.conductor.gone == {"compensator-y": "no hello within 0.4 s"}
