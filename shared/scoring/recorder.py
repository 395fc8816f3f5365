"""The scorer's logic while a run plays: every payload into the durable run log first,
then what the end of the run needs to know (who produced, who finished, the first tick).

No bus here: the scorer service feeds :meth:`Recorder.on_sample` with every raw
sample of its topics, malformed ones included (the log keeps them; re-scoring
counts them the same way).
"""

from __future__ import annotations

import threading
from collections import defaultdict
from collections.abc import Callable

import msgpack

from ..clock import now_us
from ..contract import REPLAYER, compensator_name
from ..messages import Control, Detections, MessageError, Stream, Tick, decode
from ..telemetry import Telemetry
from .records import ALIVE_TOPIC
from .runlog import RunLogWriter


class Recorder:
    """Appends every sample to the run log; tracks producers, finishes and the first tick."""

    def __init__(self, writer: RunLogWriter, telemetry: Telemetry,
                 on_first_tick: Callable[[], None] | None = None) -> None:
        self.writer = writer
        self.lock = threading.Lock()
        self.replayer_done = threading.Event()
        self.finished: set[str] = set()
        self.producers: set[str] = set()
        self._on_first_tick = on_first_tick
        self._seen_tick = False
        # per kind, as they arrived (the meta at the end of the log keeps it): what reached
        # the scorer, to hold the log and the report against (ledger.py)
        self.received: dict[str, int] = defaultdict(int)
        # results each worker's detections that arrived, and the count its end of stream
        # promised ("processed"): control goes at a higher priority than detections, so an
        # end of stream can overtake the worker's last result on the way here
        self._results: dict[str, int] = defaultdict(int)
        self._promised: dict[str, int] = {}
        tm = telemetry
        self._logged = tm.counter("lasp_scorer_records_total", "Records appended to the run log",
                                  ["kind"])
        self._age = tm.histogram("lasp_scorer_detection_age_seconds",
                                 "Data-time age of the detection behind each stream answer",
                                 ["method"])
        self._delay = tm.histogram("lasp_scorer_transport_delay_seconds",
                                   "Sender wall time to scorer receipt", ["kind"])
        # labelled `peer`: `service` is every sample's own label (the scorer)
        self._up = tm.gauge("lasp_scorer_peer_up",
                            "1 while the service's liveliness token is seen, else 0", ["peer"])
        self._gone = tm.counter("lasp_scorer_peer_gone_total",
                                "Times the service's liveliness token vanished", ["peer"])

    def on_sample(self, topic: str, payload: bytes, recv: int) -> None:
        with self.lock:
            self.writer.append(topic, payload, recv_wall=recv)
        try:
            msg = decode(payload)
        except MessageError:
            self._count("malformed")
            return
        self._count(type(msg).__name__.lower())
        if isinstance(msg, Control) and msg.op == "end_of_stream":
            if msg.sender == REPLAYER:
                self.replayer_done.set()
            else:
                self.finished.add(msg.sender)
                processed = (msg.counts or {}).get("processed")
                if isinstance(processed, int) and not isinstance(processed, bool):
                    self._promised[msg.sender] = processed
        elif isinstance(msg, Stream):
            self.producers.add(compensator_name(msg.method))
            if msg.has_source:
                self._age.labels(method=msg.method).observe((msg.t - msg.t0) / 1e6)
            self._delay.labels(kind="stream").observe(max(0, recv - msg.wall) / 1e6)
        elif isinstance(msg, Detections):
            self.producers.add(msg.worker)
            self._results[msg.worker] += 1
            self._delay.labels(kind="detections").observe(max(0, recv - msg.w_end) / 1e6)
        elif isinstance(msg, Tick) and not self._seen_tick:
            self._seen_tick = True
            if self._on_first_tick is not None:
                self._on_first_tick()

    def _count(self, kind: str) -> None:
        self.received[kind] += 1
        self._logged.labels(kind=kind).inc()

    def on_alive(self, service: str, up: bool) -> None:
        """Log a liveliness change (outages are found from these when the log is scored)."""
        payload = msgpack.packb({"service": service, "up": up}, use_bin_type=True)
        with self.lock:
            self.writer.append(ALIVE_TOPIC, payload, recv_wall=now_us())
        self._up.labels(peer=service).set(1 if up else 0)
        if not up:
            self._gone.labels(peer=service).inc()

    def pending(self, alive: frozenset[str] | set[str]) -> set[str]:
        """Producers still alive that have not sent their end of stream, and workers whose
        end of stream promised results that have not all arrived yet (alive or not: they
        were sent; the scorer's finish timeout bounds the wait)."""
        waiting = {p for p in self.producers if p not in self.finished and p in alive}
        short = {w for w, n in self._promised.items() if self._results[w] < n}
        return waiting | short
