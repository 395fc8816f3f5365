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

Where it runs: in a child process at the lowest priority (nice 19, through
shared/compute/process.py) that tails the run log on disk itself (`LogTail`). A
window's score costs about a second of CPU every few seconds; in the scorer's own
process that second held the GIL its receiving threads need to stamp each arrival
(the arrival that decides whether an answer was in time), and on a two-core host it
took the CPU from the transport of every other service. The scorer process now only
sets the gauges from the few numbers the child sends back.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..compute.cpu_budget import DEFAULT_PERIOD_US
from ..compute.process import ComputeProcess, ComputeProcessDied
from ..data.reader import Dataset
from ..telemetry import Telemetry
from .records import parse_records
from .run_report import RunReport
from .runlog import META_TOPIC, LogRecord, LogTail
from .score import score_run

log = logging.getLogger("lasp.services.scorer")

LIVE_WINDOW_S = 10.0  # seconds of scorer receive time the live gauges score
LIVE_MAX_BYTES = 64 * 1024 * 1024  # payload bytes the window holds at most
LIVE_NICE = 19  # the live scorer yields the CPU to every service of the run
LIVE_CALL_TIMEOUT_S = 120.0  # a window's score takes ~1 s; a hung child is given up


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


Summary = dict[str, Any]  # what the gauges show: queries, mAP/NDS per method, ...


def summary_of(report: RunReport) -> Summary:
    """The few numbers of a report the gauges show (what crosses from the child)."""
    online = {m: e["online"] for m, e in report.methods.items()
              if e["online"].get("mAP") is not None and not e.get("analysis_only")}
    return {
        "queries": report.queries or 0,
        "map": {m: o["mAP"] for m, o in online.items()},
        "nds": {m: o["NDS"] for m, o in online.items()},
        "offline": {w: o["mAP"] for w, o in report.offline.items() if o.get("mAP") is not None},
        "drop": {w: s["drop_rate"] for w, s in report.workers.items()
                 if s.get("drop_rate") is not None},
    }


def window_summary(records: list[LogRecord], ds: Dataset, grace_ms: float) -> Summary:
    return summary_of(score_run(parse_records(records), ds, grace_ms, with_age_bins=False,
                                with_analysis=False))


@dataclass
class _LiveState:
    """The child's side: the log it tails, its window, the world it scores against."""

    tail: LogTail
    window: LiveWindow
    ds: Dataset
    grace_ms: float


def _live_state(log_path: str, dataroot: str, version: str | None, grace_ms: float,
                span_s: float) -> _LiveState:
    return _LiveState(LogTail(log_path), LiveWindow(span_s), Dataset(dataroot, version), grace_ms)


def _score_new(state: _LiveState) -> Summary:
    """Child: take in what was appended since the last call, score the window."""
    for rec in state.tail.read_new():
        if rec.topic != META_TOPIC:  # bus samples only, as the recorder saw them
            state.window.add(rec)
    return window_summary(state.window.snapshot(), state.ds, state.grace_ms)


class LiveGauges:
    """Gauges set every few seconds from the live window (scored in a child process),
    then from the final report of the whole run."""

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
        self._thread: threading.Thread | None = None
        self.child_pid: int | None = None  # the live scorer's process, once started

    def update(self, records: list[LogRecord], ds: Dataset, grace_ms: float) -> None:
        """Score `records` here and set the gauges (tests; the service uses :meth:`start`)."""
        try:
            self.set_summary(window_summary(records, ds, grace_ms))
        except Exception:  # a live score must never stop the scorer
            log.exception("live scoring failed")

    def start(self, every_s: float, log_path: str | Path, dataroot: str | Path,
              version: str | None, grace_ms: float, span_s: float = LIVE_WINDOW_S) -> None:
        """Every `every_s` seconds until :meth:`stop`, score the last `span_s` seconds of
        the run log in a child process at nice 19 and set the gauges from it."""
        if every_s <= 0:
            return
        args = (str(log_path), str(dataroot), version, grace_ms, span_s)

        def loop() -> None:
            try:
                child = ComputeProcess(_live_state, args, share=None, name="live-score",
                                       period_us=DEFAULT_PERIOD_US, nice=LIVE_NICE)
            except Exception:
                log.exception("the live scorer did not start: no live gauges this run")
                return
            self.child_pid = child.pid
            try:
                while not self._stop.wait(every_s):
                    try:
                        self.set_summary(child.call(_score_new, timeout_s=LIVE_CALL_TIMEOUT_S))
                    except ComputeProcessDied as exc:
                        log.error("live scorer gone (%s): no more live gauges this run", exc)
                        return
                    except Exception:  # a live score must never stop the scorer
                        log.exception("live scoring failed")
            finally:
                with contextlib.suppress(Exception):
                    child.close()

        self._thread = threading.Thread(target=loop, name="lasp-live-score", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10.0)

    def set_from(self, report: RunReport) -> None:
        self.set_summary(summary_of(report))

    def set_summary(self, summary: Summary) -> None:
        self.queries.set(summary["queries"])
        for m, v in summary["map"].items():
            self.map.labels(method=m).set(v)
        for m, v in summary["nds"].items():
            self.nds.labels(method=m).set(v)
        for w, v in summary["offline"].items():
            self.offline.labels(worker=w).set(v)
        for w, v in summary["drop"].items():
            self.drop.labels(worker=w).set(v)
