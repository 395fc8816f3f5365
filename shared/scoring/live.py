"""The scorer's live Prometheus gauges: online mAP/NDS per method while the run plays,
scored over the last `LIVE_WINDOW_S` seconds of what arrived.

Why a window and not the whole run: a live score of everything so far needs every
record of the run in memory and re-scores all of it every few seconds, so the
scorer's memory and CPU grow with the length of the run (0.45 MB/s and 17 to 26 %
CPU over 190 s of playback). The gauges only have to say how the run is doing now;
the run log on disk is the record, and the final report scores all of it (the
gauges are then set from that report). A window of raw samples, evicted by receive
time, reuses the scoring code unchanged (no second implementation of the deadline
rule or of mAP to keep in step) and costs the same at minute one and at hour ten:
memory is span x input rate, with `LIVE_MAX_BYTES` as a hard cap against bursts.
Queries near the window's start may lose a stale fallback answer that arrived just
before it: a small, constant bias of a monitoring figure.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable

from ..data.reader import Dataset
from ..telemetry import Telemetry
from .records import parse_records
from .run_report import RunReport
from .runlog import LogRecord
from .score import score_run

log = logging.getLogger("lasp.services.scorer")

LIVE_WINDOW_S = 10.0  # seconds of scorer receive time the live gauges score
LIVE_MAX_BYTES = 64 * 1024 * 1024  # payload bytes the window holds at most


class LiveWindow:
    """The raw samples of the last `span_s` seconds (scorer receive time), oldest first.

    Not thread-safe: the Recorder adds and snapshots under its lock.
    """

    def __init__(self, span_s: float = LIVE_WINDOW_S, max_bytes: int = LIVE_MAX_BYTES) -> None:
        self.span_us = int(span_s * 1e6)
        self.max_bytes = max_bytes
        self.nbytes = 0  # payload bytes held
        self._items: deque[LogRecord] = deque()
        self._newest = 0

    def add(self, rec: LogRecord) -> None:
        self._items.append(rec)
        self.nbytes += len(rec.payload)
        self._newest = max(self._newest, rec.recv_wall)
        start = self._newest - self.span_us
        items = self._items
        while items and (items[0].recv_wall < start or self.nbytes > self.max_bytes):
            self.nbytes -= len(items.popleft().payload)

    def snapshot(self) -> list[LogRecord]:
        return list(self._items)

    def __len__(self) -> int:
        return len(self._items)


class LiveGauges:
    """Gauges set from a report: every few seconds from the live window, then from the
    final report of the whole run."""

    def __init__(self, telemetry: Telemetry) -> None:
        tm = telemetry
        self.map = tm.gauge("lasp_scorer_online_map",
                            "Online mAP over the live window (the whole run at the end)",
                            ["method"])
        self.nds = tm.gauge("lasp_scorer_online_nds",
                            "Online NDS over the live window (the whole run at the end)",
                            ["method"])
        self.offline = tm.gauge("lasp_scorer_offline_map",
                                "Offline mAP over the live window (the whole run at the end)",
                                ["worker"])
        self.queries = tm.gauge("lasp_scorer_queries",
                                "Query times in the live window (the whole run at the end)")
        self.drop = tm.gauge("lasp_scorer_drop_rate", "Frames the worker never took", ["worker"])
        self._stop = threading.Event()

    def update(self, records: list[LogRecord], ds: Dataset, grace_ms: float) -> None:
        try:
            self.set_from(score_run(parse_records(records), ds, grace_ms, with_age_bins=False))
        except Exception:  # a live score must never stop the scorer
            log.exception("live scoring failed")

    def start(self, every_s: float, snapshot: Callable[[], list[LogRecord]], ds: Dataset,
              grace_ms: float) -> None:
        """Score the snapshot (the live window) every `every_s` seconds on a daemon thread
        until :meth:`stop`."""
        if every_s <= 0:
            return

        def loop() -> None:
            while not self._stop.wait(every_s):
                self.update(snapshot(), ds, grace_ms)

        threading.Thread(target=loop, name="lasp-live-score", daemon=True).start()

    def stop(self) -> None:
        self._stop.set()

    def set_from(self, report: RunReport) -> None:
        self.queries.set(report.queries or 0)
        for m, e in report.methods.items():
            if e["online"].get("mAP") is not None:
                self.map.labels(method=m).set(e["online"]["mAP"])
                self.nds.labels(method=m).set(e["online"]["NDS"])
        for w, o in report.offline.items():
            if o.get("mAP") is not None:
                self.offline.labels(worker=w).set(o["mAP"])
        for w, s in report.workers.items():
            if s.get("drop_rate") is not None:
                self.drop.labels(worker=w).set(s["drop_rate"])
