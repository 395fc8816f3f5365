"""The bus over real Zenoh sessions on loopback (unique ports, no multicast).

No timing claims: waits are polls against generous deadlines that only check a
mechanism works (e.g. a hung process is noticed well before Zenoh's 10 s
default lease).
"""

from __future__ import annotations

import os
import signal
import subprocess
import textwrap
import threading
import time

import numpy as np
import pytest
import zenoh
from helpers.messages import T, det, make_boxes, make_frame, tick
from helpers.zenoh import PYTHON, connect_config, free_port, listen_config, wait_for

from lasp.shared import messages as m
from lasp.shared.boxes import Boxes
from lasp.shared.bus import QOS, Bus, BusClosed, BusConfig, BusError, Inbox
from lasp.shared.clock import now_us

RUN = "t1"


@pytest.fixture
def pair():
    """Two connected buses: ``a`` listens, ``b`` dials it."""
    port = free_port()
    with Bus(listen_config(port), RUN, "svc-a") as a, Bus(connect_config(port), RUN, "svc-b") as b:
        yield a, b, port


def child(code: str, port: int, *extra: str) -> subprocess.Popen:
    """A real process that uses the library; it prints 'ready' once its bus is open."""
    prelude = textwrap.dedent(f"""
        import sys, time
        from lasp.shared.bus import Bus, BusConfig
        CFG = BusConfig(listen=(), connect=("tcp/127.0.0.1:{port}",), multicast_scouting=False)
    """)
    return subprocess.Popen([PYTHON, "-c", prelude + textwrap.dedent(code), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_ready(proc: subprocess.Popen) -> None:
    line = proc.stdout.readline()
    assert line.strip() == "ready", proc.stderr.read()


# -- configuration -------------------------------------------------------------------------


def test_config_keys_reach_zenoh():
    cfg = BusConfig(mode="client", connect=("tcp/10.0.0.1:7447",), multicast_scouting=False,
                    shared_memory=False, lease_ms=800)
    z = cfg.to_zenoh()
    assert z.get_json("mode") == '"client"'
    assert z.get_json("scouting/multicast/enabled") == "false"
    assert z.get_json("transport/shared_memory/enabled") == "false"
    assert BusConfig().to_zenoh().get_json("transport/shared_memory/mode") == '"init"'
    assert z.get_json("transport/link/tx/lease") == "800"
    assert z.get_json("transport/link/tx/keep_alive") == "4"
    assert z.get_json("connect/endpoints") == '["tcp/10.0.0.1:7447"]'


def test_config_from_env_and_args():
    env = {"LASP_ZENOH_MODE": "router", "LASP_ZENOH_LISTEN": "tcp/0.0.0.0:7447, tcp/[::]:7448",
           "LASP_ZENOH_MULTICAST": "0", "LASP_ZENOH_SHM": "false", "LASP_ZENOH_LEASE_MS": "1500"}
    cfg = BusConfig.from_env(env)
    assert cfg.mode == "router" and cfg.listen == ("tcp/0.0.0.0:7447", "tcp/[::]:7448")
    assert not cfg.multicast_scouting and not cfg.shared_memory and cfg.lease_ms == 1500
    assert cfg.connect is None
    import argparse

    from lasp.arguments import add_bus_arguments, bus_config
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    ns = parser.parse_args(["--zenoh-connect", "tcp/r:7447", "--no-shm", "--zenoh-mode", "client"])
    cfg = bus_config(ns, env={})
    assert cfg.connect == ("tcp/r:7447",) and cfg.mode == "client" and not cfg.shared_memory
    with pytest.raises(ValueError):
        BusConfig(mode="server")
    with pytest.raises(ValueError):
        BusConfig(listen="tcp/127.0.0.1:1")  # a string, not a tuple of endpoints


def test_port_in_use_is_a_bus_error():
    port = free_port()
    with Bus(listen_config(port), RUN), pytest.raises(BusError, match="cannot open"):
        Bus(listen_config(port), RUN)


def test_publishers_have_the_family_qos(pair):
    a, _, _ = pair
    frames = a.publisher(a.topics.frames)
    assert frames._pub.congestion_control == zenoh.CongestionControl.DROP
    assert QOS["frames"].express and QOS["frames"].latest
    for key in (a.topics.ticks, a.topics.detections("w0"), a.topics.stream("kalman"),
                a.topics.control):
        assert a.publisher(key)._pub.congestion_control == zenoh.CongestionControl.BLOCK
        assert a.publisher(key)._pub.reliability == zenoh.Reliability.RELIABLE
    assert a.publisher(a.topics.ticks) is a.publisher(a.topics.ticks)  # cached
    with pytest.raises(BusError):
        a.publisher(a.topics.detections())  # wildcard
    with pytest.raises(ValueError):
        a.publisher("other/key")


# -- delivery --------------------------------------------------------------------------------


def test_every_kind_travels(pair):
    a, b, _ = pair
    t = a.topics
    msgs = {
        t.frames: make_frame(run=RUN),
        t.ticks: tick(0),
        t.detections("w0"): det(0, make_boxes(3, traj=True)),
        t.stream("zero-hold"): m.Stream(method="zero-hold", scene="s", index=0, t=T, wall=now_us(),
                                        boxes=make_boxes(2), t0=T, seq=0, worker="w0"),
        t.control: m.Control(op="end_of_stream", sender="svc-a", wall=now_us(), counts={"f": 1}),
    }
    inboxes = {key: b.subscribe(key) for key in msgs}
    for key, msg in msgs.items():
        pub = a.publisher(key)
        assert pub.wait_matched(10)
        pub.put(msg)
    for key, msg in msgs.items():
        got = inboxes[key].recv(timeout=10)
        assert type(got) is type(msg), key
    frame = inboxes[t.frames].recv(timeout=0.01)
    assert frame is None  # only one was sent


def test_reliable_topics_lose_nothing(pair):
    a, b, _ = pair
    key = a.topics.detections("w0")
    inbox = b.subscribe(b.topics.detections())
    seen: list[int] = []
    b.on(key, lambda d: seen.append(d.seq))
    pub = a.publisher(key)
    assert pub.wait_matched(10)
    boxes = make_boxes(20)
    n = 2000
    for i in range(n):
        pub.put(det(i, boxes))
    got = []
    while len(got) < n:
        d = inbox.recv(timeout=30)
        assert d is not None, f"only {len(got)} of {n} arrived"
        got.append(d.seq)
    assert got == list(range(n))
    assert wait_for(lambda: len(seen) == n, 30)
    assert seen == list(range(n))


def test_frames_are_latest_wins_behind_a_slow_consumer(pair):
    a, b, _ = pair
    latest = b.subscribe(b.topics.frames)
    pub = a.publisher(a.topics.frames)
    assert pub.wait_matched(10)
    n = 40
    for i in range(n):  # the consumer is "busy": nobody calls recv meanwhile
        pub.put(make_frame(run=RUN, index=i, jpeg_size=500))
        time.sleep(0.002)
    assert wait_for(lambda: latest.overwritten.get(b.topics.frames, 0) > 0, 10)
    assert len(latest) == 1  # older frames were replaced, not queued
    taken: list[int] = []
    while not taken or taken[-1] != n - 1:  # the newest each time, never an older one
        taken.append(latest.recv(timeout=10).index)
    assert taken == sorted(set(taken)) and len(taken) <= n // 2, taken
    assert latest.recv(timeout=0) is None and len(latest) == 0


def test_stamped_inbox_keeps_the_arrival_time_not_the_take_time(pair):
    a, b, _ = pair
    frames = b.subscribe(b.topics.frames, stamped=True)
    pub = a.publisher(a.topics.frames)
    assert pub.wait_matched(10)
    before = now_us()
    pub.put(make_frame(run=RUN, index=7, jpeg_size=500))
    assert wait_for(lambda: len(frames) == 1, 10)
    time.sleep(0.2)  # the worker is busy; the frame waits in the inbox
    arrival, frame = frames.recv(timeout=1)
    assert frame.index == 7
    assert before <= arrival <= now_us() - 150_000


def test_receiving_threads_carry_their_topic_in_the_kernel(pair):
    """`top -H`, `perf sched` and py-spy see `sub detections`, not fifteen `python`s."""
    a, _, _ = pair
    a.subscribe(a.topics.detections("w0"))
    a.on(a.topics.ticks, lambda _t: None)

    def names() -> set[str]:
        base = f"/proc/{os.getpid()}/task"
        out = set()
        for tid in os.listdir(base):
            try:
                with open(f"{base}/{tid}/comm") as f:
                    out.add(f.read().strip())
            except OSError:  # the thread ended meanwhile
                pass
        return out

    assert wait_for(lambda: {"sub detections", "sub ticks"} <= names(), 10), names()


def test_every_bus_warms_shared_memory_at_open_and_for_each_newcomer():
    """shared/bus/shm_warmup.py: a burst for every token a bus sees, at open and later."""
    port = free_port()
    seen: dict[str, int] = {}

    def count(sample: zenoh.Sample) -> None:
        sender = str(sample.key_expr).rsplit("/", 1)[1]
        seen[sender] = seen.get(sender, 0) + 1

    with Bus(listen_config(port), RUN, "svc-a") as a:
        watcher = a.session.declare_subscriber(a.topics.warmup(), count)
        assert wait_for(lambda: a.warmup_bursts >= 1, 10)  # its own token
        with Bus(connect_config(port), RUN, "svc-b") as b:
            assert wait_for(lambda: a.warmup_bursts >= 2, 10)  # a answered b's token
            assert wait_for(lambda: seen.get("svc-b", 0) >= 3, 10), seen  # b's own burst
            assert seen.get("svc-a", 0) >= 3, seen
            assert b.warmup_bursts >= 1
            with Bus(connect_config(port, shared_memory=False), RUN, "svc-c") as c:
                assert c.warmup_bursts == 0  # no shared memory, nothing to warm
                assert wait_for(lambda: a.warmup_bursts >= 3, 10)
            time.sleep(0.3)
            assert "svc-c" not in seen
        watcher.undeclare()


def test_receive_loop_survives_garbage_and_counts_it(pair):
    a, b, _ = pair
    inbox = b.subscribe(b.topics.ticks)
    calls: list[int] = []
    b.on(b.topics.ticks, lambda t: calls.append(t.index))
    pub = a.publisher(a.topics.ticks)
    assert pub.wait_matched(10)
    rng = np.random.default_rng(0)
    wrong_kind = m.encode(m.ClockProbe(t1=now_us()))
    truncated = m.encode(tick(0))[:-2]
    n_bad = 0
    for i in range(100):
        for bad in (rng.bytes(int(rng.integers(0, 300))), wrong_kind, truncated):
            pub.put_bytes(bad)
            n_bad += 1
        pub.put(tick(i))
    got = [inbox.recv(timeout=10).index for _ in range(100)]
    assert got == list(range(100))
    assert wait_for(lambda: len(calls) == 100, 10)
    assert calls == list(range(100))
    # two subscriptions each counted every bad sample
    value = b.telemetry.value("lasp_messages_malformed_total", topic="ticks")
    assert wait_for(lambda: b.telemetry.value("lasp_messages_malformed_total", topic="ticks")
                    == 2 * n_bad, 10), value


def test_callback_errors_are_counted_and_delivery_goes_on(pair):
    a, b, _ = pair
    seen: list[int] = []

    def fn(t: m.Tick) -> None:
        seen.append(t.index)
        if t.index % 2:
            raise RuntimeError("boom")

    b.on(b.topics.ticks, fn)
    pub = a.publisher(a.topics.ticks)
    assert pub.wait_matched(10)
    for i in range(10):
        pub.put(tick(i))
    assert wait_for(lambda: len(seen) == 10, 10)
    assert b.telemetry.value("lasp_callback_errors_total", topic="ticks") == 5


def test_inbox_hand_off_with_several_consumers(pair):
    a, b, _ = pair
    inbox = b.subscribe(b.topics.ticks)
    pub = a.publisher(a.topics.ticks)
    assert pub.wait_matched(10)
    got: list[list[int]] = [[], [], []]
    closed: list[int] = []

    def consume(k: int) -> None:
        try:
            while True:
                t = inbox.recv(timeout=30)
                if t is not None:
                    got[k].append(t.index)
        except BusClosed:
            closed.append(k)

    threads = [threading.Thread(target=consume, args=(k,), daemon=True) for k in range(3)]
    for th in threads:
        th.start()
    n = 300
    for i in range(n):
        pub.put(tick(i))
    assert wait_for(lambda: sum(map(len, got)) == n, 30)
    assert sorted(i for g in got for i in g) == list(range(n))  # each taken exactly once
    inbox.close()  # every blocked consumer wakes up
    for th in threads:
        th.join(10)
    assert sorted(closed) == [0, 1, 2]


def test_recv_waits_out_its_timeout_after_a_stale_signal(pair):
    a, b, _ = pair
    inbox = b.subscribe(b.topics.ticks)
    pub = a.publisher(a.topics.ticks)
    assert pub.wait_matched(10)
    pub.put(tick(0))
    assert wait_for(lambda: len(inbox) == 1, 10)
    assert inbox.recv(timeout=0).index == 0  # taken without a wait: the signal is still up
    start = time.monotonic()
    assert inbox.recv(timeout=0.3) is None
    assert 0.25 <= time.monotonic() - start < 5
    pub.put(tick(1))
    assert inbox.recv(timeout=10).index == 1


def test_inbox_slots_keep_their_newest_and_wait_behind_ordered_items():
    inbox: Inbox = Inbox()
    inbox.put("f1", "frames")
    inbox.put("t1")
    inbox.put("f2", "frames")
    inbox.put("t2")
    assert len(inbox) == 3 and inbox.overwritten == {"frames": 1}
    assert [inbox.recv(0) for _ in range(3)] == ["t1", "t2", "f2"]
    assert inbox.recv(0) is None
    inbox.put("t3")
    inbox.end()
    assert inbox.recv(0) == "t3"  # what waits is still taken after the end
    with pytest.raises(BusClosed):
        inbox.recv(0)


def test_closing_an_inbox_undeclares_its_subscription(pair):
    a, b, _ = pair
    inbox = b.subscribe(b.topics.ticks)
    pub = a.publisher(a.topics.ticks)
    assert pub.wait_matched(10)
    inbox.close()
    assert wait_for(lambda: not pub.matched, 10)
    assert list(inbox) == []


def test_close_wakes_a_blocked_recv():
    port = free_port()
    bus = Bus(listen_config(port), RUN)
    inbox = bus.subscribe(bus.topics.ticks)
    outcome: list[str] = []

    def consume() -> None:
        try:
            inbox.recv()  # no timeout: only the close can end this
        except BusClosed:
            outcome.append("closed")

    th = threading.Thread(target=consume, daemon=True)
    th.start()
    time.sleep(0.1)
    bus.close()
    th.join(10)
    assert outcome == ["closed"]
    assert bus.closed
    assert list(inbox) == []  # iteration ends at once
    bus.close()  # idempotent


# -- liveliness --------------------------------------------------------------------------------


ALIVE_CHILD = """
with Bus(CFG, run=sys.argv[1], service="child"):
    print("ready", flush=True)
    while True:
        time.sleep(0.1)
"""


@pytest.mark.parametrize("how", ["kill", "stop"])
def test_token_vanishes_when_a_child_dies_or_hangs(how):
    port = free_port()
    with Bus(listen_config(port), RUN, "observer") as bus:
        watcher = bus.watch_alive()
        assert watcher.wait("observer", True, 10)
        proc = child(ALIVE_CHILD, port, RUN)
        try:
            wait_ready(proc)
            assert watcher.wait("child", True, 10)
            assert "child" in watcher.alive
            os.kill(proc.pid, signal.SIGKILL if how == "kill" else signal.SIGSTOP)
            # A hung process is only noticed by its link lease (1 s here, 10 s by default),
            # so 5 s separates the mechanism working from not working.
            assert watcher.wait("child", False, 5), watcher.events
            assert [e[1:] for e in watcher.events if e[1] == "child"] == [
                ("child", True), ("child", False)]
        finally:
            proc.kill()
            if how == "stop":
                os.kill(proc.pid, signal.SIGCONT)
            proc.wait(10)


# -- process lifecycle --------------------------------------------------------------------------


def test_process_with_callback_subscriber_exits_without_close():
    port = free_port()
    code = """
    bus = Bus(CFG, run=sys.argv[1], service="leaky")
    bus.on(bus.topics.ticks, lambda msg: None)
    bus.subscribe(bus.topics.frames)
    bus.watch_alive()
    print("ready", flush=True)
    # no close: the script just ends
    """
    with Bus(listen_config(port), RUN):
        proc = child(code, port, RUN)
        wait_ready(proc)
        assert proc.wait(timeout=20) == 0, proc.stderr.read()


def test_blocked_recv_is_interruptible_by_ctrl_c():
    port = free_port()
    # Ctrl-C reaches a foreground program with Python's KeyboardInterrupt handler; a job a
    # non-interactive shell put in the background (`./dev test &`) inherits SIGINT ignored,
    # and Python then installs no handler, so the child sets the one a terminal would give
    code = """
    import faulthandler, signal
    signal.signal(signal.SIGINT, signal.default_int_handler)
    with Bus(CFG, run=sys.argv[1]) as bus:
        inbox = bus.subscribe(bus.topics.ticks)
        # a hang anywhere from here on prints every thread's stack and fails (exit 1)
        faulthandler.dump_traceback_later(15, exit=True)
        print("ready", flush=True)
        try:
            inbox.recv()
        except KeyboardInterrupt:
            print("interrupted", flush=True)
    """
    with Bus(listen_config(port), RUN):
        proc = child(code, port, RUN)
        wait_ready(proc)
        time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0, proc.stderr.read()
        assert proc.stdout.read().strip() == "interrupted"


def test_clients_talk_through_a_router_bus():
    port = free_port()
    router = BusConfig(mode="router", listen=(f"tcp/127.0.0.1:{port}",), connect=(),
                       multicast_scouting=False)
    client = BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",), multicast_scouting=False)
    with Bus(router, RUN, "router"), Bus(client, RUN, "c1") as c1, Bus(client, RUN, "c2") as c2:
        inbox = c2.subscribe(c2.topics.stream())
        pub = c1.publisher(c1.topics.stream("cv"))
        assert pub.wait_matched(10)
        pub.put(m.Stream(method="cv", scene="s", index=0, t=T, wall=now_us(), boxes=Boxes.empty()))
        assert inbox.recv(timeout=10).method == "cv"
        assert c2.watch_alive().wait("c1", True, 10)
