"""Run time: the epoch that maps data time to wall time, its server, offsets, sleeping.

A run has an epoch ``(w0, t0, rate)``: data time ``t`` is due at wall time
``w = w0 + (t - t0) / rate`` (int64 µs throughout). The replayer fixes it when
playback starts and serves it on the queryable ``lasp/<run>/clock``
(:class:`ClockServer`). The same query is an NTP-style probe: the client sends
its wall time t1, the server answers with its receive time t2 and send time
t3, the client notes t4 on receipt; then

    offset = ((t2 - t1) + (t3 - t4)) / 2      (server clock - client clock)
    delay  = (t4 - t1) - (t3 - t2)            (round trip minus server time)

and the sample of least delay among several is kept (:func:`measure_offset`).
A service on another host uses ``epoch.local(offset)`` to schedule by its own
clock.

:func:`sleep_until` is the replayer's timer: sleep until ``spin_us`` before the
deadline, then spin, because ``time.sleep`` alone oversleeps by 50-100+ µs
unpredictably (see ``bench/bench_transport.py`` for the measured jitter).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import zenoh

from .messages import ClockProbe, ClockReply, MessageError, decode, encode
from .topics import Topics

if TYPE_CHECKING:
    from .bus import Bus

log = logging.getLogger(__name__)

__all__ = [
    "ClockError", "ClockServer", "Epoch", "OffsetEstimate", "VirtualClock", "fetch_epoch",
    "measure_offset", "now_us", "offset_delay", "probe", "sleep_until", "use_virtual_clock",
    "virtual_clock",
]


class ClockError(RuntimeError):
    """No clock answered in time, or its answers were unusable."""


class VirtualClock:
    """The simulated clock's time (LASP_CLOCK=sim): µs on the wall axis, moved only by the
    barrier's rounds (shared/simclock/), never by the wall clock; it never goes back."""

    def __init__(self, start_us: int) -> None:
        self._us = int(start_us)

    def now_us(self) -> int:
        return self._us

    def set(self, us: int) -> None:
        if us > self._us:
            self._us = int(us)


_virtual: VirtualClock | None = None  # this process's clock in a simulated run


def use_virtual_clock(clock: VirtualClock | None) -> None:
    """Make :func:`now_us` read `clock` in this process (None: the wall clock again)."""
    global _virtual
    _virtual = clock


def virtual_clock() -> VirtualClock | None:
    """This process's virtual clock, None when it runs on the wall clock."""
    return _virtual


def now_us() -> int:
    """The run's clock in int64 µs: the wall (realtime) clock, or in a simulated run the
    virtual clock (every stamp a service puts on a message comes from here)."""
    clock = _virtual
    if clock is not None:
        return clock.now_us()
    return time.time_ns() // 1000


@dataclass(frozen=True)
class Epoch:
    """``w = w0 + (t - t0) / rate`` (``rate`` 2.0 plays twice as fast as real time)."""

    w0: int  # wall µs at which data time t0 is played
    t0: int  # data µs
    rate: float = 1.0

    def __post_init__(self) -> None:
        if not 1e-3 <= self.rate <= 1e3:
            raise ValueError(f"rate {self.rate} outside [0.001, 1000]")

    def wall(self, t: int) -> int:
        """The wall time (µs) at which data time ``t`` is due."""
        if self.rate == 1.0:
            return self.w0 + (t - self.t0)
        return self.w0 + round((t - self.t0) / self.rate)

    def data(self, w: int) -> int:
        """The data time (µs) playing at wall time ``w``."""
        if self.rate == 1.0:
            return self.t0 + (w - self.w0)
        return self.t0 + round((w - self.w0) * self.rate)

    def local(self, offset_us: int) -> Epoch:
        """This epoch on a clock that reads ``offset_us`` less than the server's."""
        return Epoch(self.w0 - offset_us, self.t0, self.rate)


@dataclass(frozen=True)
class OffsetEstimate:
    """``server wall ≈ local wall + offset_us``, from the least-delay probe."""

    offset_us: int
    delay_us: int  # round trip of that probe, minus server time
    samples: int


def _session(x: Any) -> Any:
    """A :class:`~lasp.shared.bus.Bus` (its ``get``) or a bare zenoh session."""
    return x


class ClockServer:
    """The replayer's clock queryable: epoch (once set) and probe answers.

    Queries are answered from one daemon thread; t2 is taken as soon as the
    query leaves Zenoh's channel, t3 just before the reply.
    """

    def __init__(self, bus: Bus, epoch: Epoch | None = None) -> None:
        self._epoch = epoch
        self._lock = threading.Lock()
        self.answered = 0
        self.key = Topics(bus.run).clock
        self._q = bus.queryable(self.key)
        self._thread = threading.Thread(target=self._serve, name="lasp-clock", daemon=True)
        self._thread.start()

    @property
    def epoch(self) -> Epoch | None:
        with self._lock:
            return self._epoch

    def set_epoch(self, epoch: Epoch) -> None:
        with self._lock:
            self._epoch = epoch

    def _serve(self) -> None:
        handler = self._q.handler
        while True:
            try:
                query = handler.recv()
            except zenoh.ZError:
                return  # queryable undeclared or session closed
            t2 = now_us()
            try:
                self._answer(query, t2)
            except Exception:  # a broken query must not stop the clock
                log.exception("clock: failed to answer a query")
            finally:
                query.drop()

    def _answer(self, query: zenoh.Query, t2: int) -> None:
        t1 = t2
        if query.payload is not None:
            try:
                t1 = decode(query.payload.to_bytes(), ClockProbe).t1
            except MessageError as err:
                log.warning("clock: malformed probe dropped: %s", err)
                query.reply_err(str(err).encode())
                return
        ep = self.epoch
        epoch = {} if ep is None else {"w0": ep.w0, "t0": ep.t0, "rate": ep.rate}
        reply = ClockReply(t1=t1, t2=t2, t3=max(now_us(), t2), **epoch)
        query.reply(self.key, encode(reply))
        self.answered += 1

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._q.undeclare()


def probe(session: Any, run: str, timeout: float = 1.0) -> tuple[ClockReply, int] | None:
    """One probe: (reply, t4), or None if no clock answered within ``timeout`` s."""
    sess = _session(session)
    key = Topics(run).clock
    t1 = now_us()
    replies = sess.get(key, payload=encode(ClockProbe(t1=t1)), timeout=timeout)  # Bus or session
    for reply in replies:
        t4 = now_us()
        if reply.ok is None:
            continue
        try:
            msg = decode(reply.ok.payload.to_bytes(), ClockReply)
        except MessageError as err:
            log.warning("clock: malformed reply dropped: %s", err)
            continue
        if msg.t1 == t1:
            return msg, t4
    return None


def fetch_epoch(session: Any, run: str, timeout: float = 10.0) -> Epoch:
    """The run epoch from the replayer, waiting up to ``timeout`` s for it to be set."""
    deadline = time.monotonic() + timeout
    while True:
        remaining = deadline - time.monotonic()
        got = probe(session, run, timeout=max(0.05, min(1.0, remaining)))
        if got is not None and got[0].w0 is not None:
            r = got[0]
            return Epoch(r.w0, r.t0, r.rate)
        if time.monotonic() >= deadline:
            state = "no clock answered" if got is None else "the epoch is not set yet"
            raise ClockError(f"no epoch for run {run!r} within {timeout} s ({state})")
        time.sleep(0.02)


def offset_delay(t1: int, t2: int, t3: int, t4: int) -> tuple[int, int]:
    """NTP's (offset, delay) of one probe: server - client clock, and network round trip."""
    return ((t2 - t1) + (t3 - t4)) // 2, (t4 - t1) - (t3 - t2)


def measure_offset(session: Any, run: str, n: int = 8, timeout: float = 5.0) -> OffsetEstimate:
    """Clock offset to the replayer from ``n`` probes, keeping the least-delay one."""
    if n < 1:
        raise ValueError("n must be >= 1")
    deadline = time.monotonic() + timeout
    best: tuple[int, int] | None = None  # (delay, offset)
    got = 0
    while got < n:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        res = probe(session, run, timeout=min(1.0, remaining))
        if res is None:
            time.sleep(0.02)
            continue
        r, t4 = res
        offset, delay = offset_delay(r.t1, r.t2, r.t3, t4)
        got += 1
        if best is None or delay < best[0]:
            best = (delay, offset)
    if best is None:
        raise ClockError(f"no clock of run {run!r} answered within {timeout} s")
    return OffsetEstimate(offset_us=best[1], delay_us=max(0, best[0]), samples=got)


def sleep_until(wall_us: int, spin_us: int = 1000) -> int:
    """Wait until the wall clock reaches ``wall_us``; returns how late we woke (µs, >= 0).

    Sleeps until ``spin_us`` before the deadline, then busy-waits (costs at most
    ``spin_us`` of CPU per call: ~1.2 % of a core at 12 Hz with the default).
    """
    while True:
        remaining = wall_us - now_us()
        if remaining <= spin_us:
            break
        time.sleep((remaining - spin_us) / 1e6)
    while True:
        late = now_us() - wall_us
        if late >= 0:
            return late
