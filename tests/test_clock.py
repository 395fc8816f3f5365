"""Run clock: epoch arithmetic, the replayer's queryable, NTP-style offset probes."""

from __future__ import annotations

import pytest
from helpers.zenoh import connect_config, free_port, listen_config

from lasp.shared import messages as m
from lasp.shared.bus import Bus
from lasp.shared.clock import (
    ClockError,
    ClockServer,
    Epoch,
    fetch_epoch,
    measure_offset,
    now_us,
    offset_delay,
    probe,
    sleep_until,
)

RUN = "clk"
T0 = 1_533_151_603_547_590


def test_epoch_maps_both_ways():
    ep = Epoch(w0=1_700_000_000_000_000, t0=T0, rate=1.0)
    assert ep.wall(T0) == ep.w0
    assert ep.wall(T0 + 83_333) == ep.w0 + 83_333
    fast = Epoch(w0=ep.w0, t0=T0, rate=2.0)
    assert fast.wall(T0 + 1_000_000) == ep.w0 + 500_000
    assert fast.data(fast.wall(T0 + 123_456)) == T0 + 123_456
    slow = Epoch(w0=ep.w0, t0=T0, rate=0.25)
    assert slow.wall(T0 + 1000) == ep.w0 + 4000 and slow.data(ep.w0 + 4000) == T0 + 1000
    assert isinstance(fast.wall(T0 + 1), int)
    # a client whose clock reads 300 µs less than the server's schedules 300 µs earlier
    assert ep.local(300).wall(T0) == ep.w0 - 300
    with pytest.raises(ValueError):
        Epoch(0, 0, rate=0.0)


def test_offset_formula():
    # client clock = server clock - 1000 µs; 200 µs each way; server holds it 50 µs
    server_at_t1 = 10_000
    t1 = server_at_t1 - 1000
    t2 = server_at_t1 + 200
    t3 = t2 + 50
    t4 = (t3 + 200) - 1000
    assert offset_delay(t1, t2, t3, t4) == (1000, 400)


def test_sleep_until_never_wakes_early():
    for ahead in (0, 500, 3000, -1000):
        target = now_us() + ahead
        late = sleep_until(target)
        assert now_us() >= target and late >= 0


def test_fetch_epoch_and_probe_over_the_bus():
    port = free_port()
    with Bus(listen_config(port), RUN, "replayer") as rep, Bus(connect_config(port), RUN) as cli:
        server = ClockServer(rep)
        with pytest.raises(ClockError, match="not set"):
            fetch_epoch(cli, RUN, timeout=1.0)  # the clock answers, but has no epoch yet
        ep = Epoch(w0=now_us() + 2_000_000, t0=T0, rate=1.5)
        server.set_epoch(ep)
        assert fetch_epoch(cli, RUN, timeout=10) == ep
        assert fetch_epoch(cli.session, RUN, timeout=10) == ep  # a bare zenoh session too
        est = measure_offset(cli, RUN, n=8)
        assert est.samples == 8 and est.delay_us >= 0
        assert abs(est.offset_us) < 50_000  # same host, same clock: ~0 (bound is generous)
        assert server.answered >= 10


def test_no_clock_is_a_clock_error():
    port = free_port()
    with Bus(listen_config(port), RUN) as bus:
        assert probe(bus, RUN, timeout=0.2) is None
        with pytest.raises(ClockError, match="no clock answered"):
            fetch_epoch(bus, RUN, timeout=0.3)
        with pytest.raises(ClockError):
            measure_offset(bus, RUN, n=2, timeout=0.3)


def test_malformed_probe_gets_an_error_reply_and_the_clock_goes_on():
    port = free_port()
    with Bus(listen_config(port), RUN) as rep, Bus(connect_config(port), RUN) as cli:
        ClockServer(rep, Epoch(now_us(), T0))
        # the queryable is reachable once a valid probe is answered (declarations take a
        # moment to reach the other session; a get sent before then has no one to reply)
        assert fetch_epoch(cli, RUN, timeout=5).t0 == T0
        replies = list(cli.session.get(rep.topics.clock, payload=b"\x93garbage", timeout=5))
        assert len(replies) == 1 and replies[0].err is not None
        replies = list(cli.session.get(rep.topics.clock, timeout=5))  # no payload: epoch only
        reply = m.decode(replies[0].ok.payload.to_bytes(), m.ClockReply)
        assert reply.t0 == T0
        assert fetch_epoch(cli, RUN, timeout=5).t0 == T0
