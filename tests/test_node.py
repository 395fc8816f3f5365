"""The node loop on real Zenoh sessions: typed events in order, latest-wins frames, built-in end."""

from __future__ import annotations

import threading
import time

import pytest
from helpers.messages import det, make_frame, tick
from helpers.zenoh import connect_config, endpoint, free_port, listen_config, wait_for

from lasp.shared import messages as m
from lasp.shared.bus import Bus, BusConfig
from lasp.shared.clock import now_us
from lasp.shared.contract import ContractError, NodeSpec
from lasp.shared.node import Node, NodeConfig, node_spec

RUN = "t1"
COMP = node_spec("compensator", subscribes=("ticks", "detections"), publishes=("stream",))
DET = node_spec("detector", subscribes=("frames",), publishes=("detections",))


@pytest.fixture
def world():
    """A listening bus (the 'replayer' side) and a port for a node to dial."""
    port = free_port()
    with Bus(listen_config(port), RUN, "replayer") as bus:
        yield bus, port


def _node(port: int, name: str, spec: NodeSpec) -> Node:
    return Node(NodeConfig(run=RUN, bus=connect_config(port), log_level="WARNING"), name, spec)


def _eos(sender: str = "replayer") -> m.Control:
    return m.Control(op="end_of_stream", sender=sender, wall=now_us(), counts={})


def _collect(node: Node, out: list, **kw) -> threading.Thread:
    th = threading.Thread(target=lambda: out.extend(node.events(**kw)), daemon=True)
    th.start()
    return th


def test_events_come_in_order_and_end_after_the_replayers_end_and_drain(world) -> None:
    bus, port = world
    with _node(port, "compensator-x", COMP) as node:
        node.subscribe("ticks")
        node.subscribe("detections")
        node.subscribe("control")
        got: list = []
        th = _collect(node, got, drain_s=0.3)
        assert node.bus.session is not None
        pub_t, pub_d = bus.publisher(bus.topics.ticks), bus.publisher(bus.topics.detections("w0"))
        assert wait_for(lambda: pub_t.matched and pub_d.matched, 10)
        for i in range(5):
            pub_t.put(tick(i))
            pub_d.put(det(i))
        bus.publish(bus.topics.control, _eos("detector-0"))  # not the replayer: no end
        assert wait_for(lambda: len(got) >= 11, 10)
        assert th.is_alive() and not node.ended.is_set()
        t_end = time.monotonic()
        bus.publish(bus.topics.control, _eos())
        th.join(10)
        assert not th.is_alive()
        assert time.monotonic() - t_end >= 0.25  # the drain was kept
        # in order within a family (across families Zenoh's priorities may reorder)
        for fam in ("ticks", "detections"):
            idx = [e.message.index for e in got if e.family == fam]
            assert idx == list(range(5)), fam
        assert [e.message.sender for e in got if e.family == "control"] == [
            "detector-0", "replayer"]
        assert all(e.arrival_us > 0 for e in got)


def test_frames_are_latest_wins_and_overwritten_ones_counted(world) -> None:
    bus, port = world
    with _node(port, "detector-0", DET) as node:
        node.subscribe("frames")
        pub = bus.publisher(bus.topics.frames)
        assert wait_for(lambda: pub.matched, 10)
        for i in range(6):
            pub.put(make_frame(index=i))
            time.sleep(0.05)
        assert wait_for(lambda: node.overwritten.get("frames", 0) >= 5, 10)
        ev = next(node.events(idle_s=1.0))
        assert ev.family == "frames" and ev.message.index == 5
        assert node.overwritten["frames"] == 5


def test_a_shutdown_control_stops_the_loop_at_once(world) -> None:
    bus, port = world
    with _node(port, "compensator-x", COMP) as node:
        got: list = []
        th = _collect(node, got, drain_s=60.0)
        pub = bus.publisher(bus.topics.control)
        assert wait_for(lambda: pub.matched, 10)
        pub.put(m.Control(op="shutdown", sender="operator", wall=now_us(), counts={}))
        th.join(5)
        assert not th.is_alive() and node.stop.is_set()


def test_finish_sends_this_nodes_end_of_stream(world) -> None:
    bus, port = world
    inbox = bus.subscribe(bus.topics.control)
    with _node(port, "compensator-x", COMP) as node:
        assert wait_for(lambda: node.publisher("control").matched, 10)
        node.finish({"ticks": 3})
    got = inbox.recv(5)
    assert got.op == "end_of_stream" and got.sender == "compensator-x"
    assert got.counts == {"ticks": 3}


def test_undeclared_topics_are_refused(world) -> None:
    _, port = world
    with _node(port, "detector-0", DET) as node:
        with pytest.raises(ContractError, match="did not declare"):
            node.publisher("stream", "x")
        with pytest.raises(ContractError, match="did not declare"):
            node.subscribe("ticks")


def test_the_harness_families_are_the_nodes_own() -> None:
    # with the simulated clock's barrier: a detector hears `advance` and sends `done`
    assert set(DET.subscribes) == {"frames", "control", "alive", "warmup", "advance"}
    assert set(DET.publishes) == {"detections", "control", "alive", "warmup", "done"}
    router = node_spec("router")  # no control in the router's row of the contract
    assert set(router.subscribes) == set(router.publishes) == {"alive", "warmup"}
    assert node_spec("detector", ("frames", "control")).subscribes.count("control") == 1
    with pytest.raises(ValueError, match="seconds >= 0"):
        NodeConfig(upstream_timeout=-1)


def test_a_bare_spec_still_gets_control_and_liveliness(world) -> None:
    bus, port = world
    bare = NodeSpec("compensator", subscribes=("ticks",), publishes=("stream",))
    with _node(port, "compensator-x", bare) as node:
        assert node.alive is not None and node.alive.wait("replayer", True, 10)
        got: list = []
        th = _collect(node, got)
        pub = bus.publisher(bus.topics.control)
        assert wait_for(lambda: pub.matched, 10)
        pub.put(_eos())
        th.join(5)
        assert not th.is_alive() and node.ended.is_set()
        assert got == []  # control not subscribed: it ends the loop, it is no event


def test_liveliness_changes_are_events_starting_with_who_is_up() -> None:
    port = free_port()
    router = BusConfig(mode="router", listen=(endpoint(port),), connect=(),
                       multicast_scouting=False)
    client = BusConfig(mode="client", connect=(endpoint(port),), multicast_scouting=False)
    config = NodeConfig(run=RUN, bus=client, log_level="WARNING")
    with Bus(router, RUN, "replayer"), Node(config, "compensator-x", COMP) as node:
        assert node.alive.wait("replayer", True, 10)
        node.subscribe("alive")
        got: list = []
        th = _collect(node, got)

        def seen(up: bool) -> set[str]:
            return {e.message.service for e in list(got) if e.message.up == up}

        assert wait_for(lambda: {"replayer", "compensator-x"} <= seen(True), 10), got
        with Bus(client, RUN, "other"):
            assert wait_for(lambda: "other" in seen(True), 10), got
        assert wait_for(lambda: "other" in seen(False), 10), got
        assert {e.family for e in got} == {"alive"}
        node.stop.set()
        th.join(5)
        assert not th.is_alive()


def test_recorded_families_come_as_raw_samples_malformed_ones_too(world) -> None:
    bus, port = world
    scorer = node_spec("scorer", subscribes=("ticks",))
    with _node(port, "scorer", scorer) as node:
        node.record("ticks")
        got: list = []
        th = _collect(node, got)
        pub = bus.publisher(bus.topics.ticks)
        assert wait_for(lambda: pub.matched, 10)
        pub.put(tick(0))
        pub.put_bytes(b"garbage")
        assert wait_for(lambda: len(got) == 2, 10), got
        assert [e.family for e in got] == ["ticks", "ticks"]
        assert got[0].message.key == bus.topics.ticks
        assert m.decode(got[0].message.payload).index == 0
        assert got[1].message.payload == b"garbage" and got[1].arrival_us > 0
        node.stop.set()
        th.join(5)


def test_done_ends_the_loop_before_the_drain(world) -> None:
    bus, port = world
    with _node(port, "compensator-x", COMP) as node:
        node.subscribe("ticks")
        pub = bus.publisher(bus.topics.control)
        assert wait_for(lambda: pub.matched, 10)
        pub.put(_eos())
        assert wait_for(node.ended.is_set, 10)
        start = time.monotonic()
        assert list(node.events(drain_s=30.0, done=lambda: True)) == []
        assert time.monotonic() - start < 5


def test_a_stopped_loop_leaves_its_backlog(world) -> None:
    bus, port = world
    with _node(port, "compensator-x", COMP) as node:
        node.subscribe("ticks")
        pub = bus.publisher(bus.topics.ticks)
        assert wait_for(lambda: pub.matched, 10)
        node.stop.set()
        for i in range(3):
            pub.put(tick(i))
        assert list(node.events()) == []
        assert wait_for(lambda: len(node._inbox) == 3, 10)
        assert [e.message.index for e in node.backlog()] == [0, 1, 2]
        assert list(node.backlog()) == []


def test_a_node_cut_off_from_its_router_waits_for_the_link_not_the_upstream_timeout() -> None:
    """The router goes for far longer than the upstream timeout and comes back (an engine
    restarting it): the node saw its own token go with everyone's, so the replayer's
    absence meanwhile says nothing and its run goes on. The replayer gone while the link
    is up still ends it after the timeout."""
    port = free_port()
    router = BusConfig(mode="router", listen=(endpoint(port),), connect=(),
                       multicast_scouting=False)
    client = BusConfig(mode="client", connect=(endpoint(port),), multicast_scouting=False)
    config = NodeConfig(run=RUN, bus=client, log_level="WARNING", upstream_timeout=0.3)
    first = Bus(router, RUN, "router")
    with Bus(client, RUN, "replayer") as replayer, Node(config, "compensator-x", COMP) as node:
        assert node.alive.wait("replayer", True, 10)
        got: list = []
        th = _collect(node, got)
        first.close()  # the router is gone, and with it every token the node saw
        assert node.alive.wait("compensator-x", False, 10)
        time.sleep(1.5)  # the router stays away 5x the upstream timeout
        with Bus(router, RUN, "router"):
            assert node.alive.wait("replayer", True, 20)
            assert node.alive.wait("compensator-x", True, 10)
            assert th.is_alive() and not node.lost.is_set()
            replayer.close()  # now the replayer goes while the link is up
            assert wait_for(node.lost.is_set, 10)
            th.join(10)
            assert not th.is_alive()


def test_a_stop_signal_while_the_node_closes_is_a_flag_not_a_kill(world, monkeypatch) -> None:
    """The launcher SIGTERMs every service once the report is written; one that is already
    closing its session must end with its own code, so the node keeps its handler until
    its teardown is over (restoring it first made such a service die of -SIGTERM)."""
    import os
    import signal

    _, port = world
    node = _node(port, "detector-x", DET)
    seen: list[int] = []

    def outside(signum: int, _frame: object) -> None:  # what the process had before
        seen.append(signum)

    previous = signal.signal(signal.SIGTERM, outside)
    try:
        with node:
            real_close = node.bus.close

            def close_then_signalled() -> None:
                real_close()
                os.kill(os.getpid(), signal.SIGTERM)  # arrives mid-teardown

            monkeypatch.setattr(node.bus, "close", close_then_signalled)
        assert node.stop.is_set()  # the node's own handler took it
        assert seen == []  # the handler outside the node never saw it
        assert signal.getsignal(signal.SIGTERM) is outside  # restored after all
    finally:
        signal.signal(signal.SIGTERM, previous)
