"""The scorer's live Prometheus gauges: online mAP/NDS per method while the run plays."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from ..data.reader import Dataset
from ..telemetry import Telemetry
from .records import parse_records
from .run_report import RunReport
from .runlog import LogRecord
from .score import score_run

log = logging.getLogger("lasp.services.scorer")


class LiveGauges:
    """Gauges set from a report (live ones every few seconds, then the final one)."""

    def __init__(self, telemetry: Telemetry) -> None:
        tm = telemetry
        self.map = tm.gauge("lasp_scorer_online_map", "Online mAP so far", ["method"])
        self.nds = tm.gauge("lasp_scorer_online_nds", "Online NDS so far", ["method"])
        self.offline = tm.gauge("lasp_scorer_offline_map", "Offline mAP so far", ["worker"])
        self.queries = tm.gauge("lasp_scorer_queries", "Query times seen so far")
        self.drop = tm.gauge("lasp_scorer_drop_rate", "Frames the worker never took", ["worker"])
        self._stop = threading.Event()

    def update(self, records: list[LogRecord], ds: Dataset, grace_ms: float) -> None:
        try:
            self.set_from(score_run(parse_records(records), ds, grace_ms, with_age_bins=False))
        except Exception:  # a live score must never stop the scorer
            log.exception("live scoring failed")

    def start(self, every_s: float, snapshot: Callable[[], list[LogRecord]], ds: Dataset,
              grace_ms: float) -> None:
        """Score the snapshot every `every_s` seconds on a daemon thread until :meth:`stop`."""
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
