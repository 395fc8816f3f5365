"""`lasp serve scorer`: logs every message it receives, scores the run, writes the report.

Ground truth comes from the dataroot, never from the bus. Each received payload
is appended to the durable run log first (`<out>/run.log`), so a crash loses
nothing and `lasp score --log` gives the same numbers. While the run plays,
Prometheus gauges show the online mAP/NDS per method; after the replayer's end
of stream the scorer waits for the workers and compensators that are still
alive to finish, then scores the log and writes report.json/.md and plots.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
import time
from pathlib import Path

from lasp.shared.scoring.run_report import RunReport

from .common import add_common_arguments, service

log = logging.getLogger("lasp.services.scorer")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p)
    env = os.environ.get
    p.add_argument("--data", default=env("LASP_DATA"), help="dataroot (env LASP_DATA)")
    p.add_argument("--version", default=None)
    p.add_argument(
        "--out",
        default=env("LASP_OUT", "runs/latest"),
        help="run folder: run.log and the report (env LASP_OUT)",
    )
    p.add_argument(
        "--grace-ms",
        type=float,
        default=float(env("LASP_GRACE_MS", "50")),
        help="an answer counts for its query if it arrived by w(t_q) + grace",
    )
    p.add_argument(
        "--finish-timeout",
        type=float,
        default=30.0,
        help="seconds to wait after end of stream for live services to finish",
    )
    p.add_argument(
        "--live-every",
        type=float,
        default=float(env("LASP_LIVE_EVERY") or 5.0),
        help="seconds between live scores (0 = off; env LASP_LIVE_EVERY)",
    )
    p.add_argument(
        "--detector-label",
        default=env("LASP_DETECTOR_LABEL", ""),
        help="what produced the detections, written in the report",
    )


class _Recorder:
    """Appends every sample to the run log and tracks what the run-control logic needs."""

    def __init__(self, rt, writer) -> None:
        from lasp.shared.clock import now_us
        from lasp.shared.messages import Control, Detections, MessageError, Stream, decode

        self._now, self._decode, self._err = now_us, decode, MessageError
        self._Control, self._Stream, self._Detections = Control, Stream, Detections
        self.rt, self.writer = rt, writer
        self.lock = threading.Lock()
        self.records: list = []
        self.replayer_done = threading.Event()
        self.finished: set[str] = set()
        self.producers: set[str] = set()
        self.first_tick = threading.Event()
        tm = rt.telemetry
        self.logged = tm.counter(
            "lasp_scorer_records_total", "Records appended to the run log", ["kind"]
        )
        self.age = tm.histogram(
            "lasp_scorer_detection_age_seconds",
            "Data-time age of the detection behind each stream answer",
            ["method"],
        )
        self.delay = tm.histogram(
            "lasp_scorer_transport_delay_seconds", "Sender wall time to scorer receipt", ["kind"]
        )

    def on_sample(self, sample) -> None:
        from lasp.shared.scoring.runlog import LogRecord

        recv = self._now()
        topic = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        with self.lock:
            self.writer.append(topic, payload, recv_wall=recv)
            self.records.append(LogRecord(recv, topic, payload))
        try:
            msg = self._decode(payload)
        except self._err:
            self.logged.labels(kind="malformed").inc()
            return
        kind = type(msg).__name__.lower()
        self.logged.labels(kind=kind).inc()
        if isinstance(msg, self._Control) and msg.op == "end_of_stream":
            if msg.sender == "replayer":
                self.replayer_done.set()
            else:
                self.finished.add(msg.sender)
        elif isinstance(msg, self._Stream):
            self.producers.add(f"compensator-{msg.method}")
            if msg.has_source:
                self.age.labels(method=msg.method).observe((msg.t - msg.t0) / 1e6)
            self.delay.labels(kind="stream").observe(max(0, recv - msg.wall) / 1e6)
        elif isinstance(msg, self._Detections):
            self.producers.add(msg.worker)
            self.delay.labels(kind="detections").observe(max(0, recv - msg.w_end) / 1e6)
        elif kind == "tick":
            self.first_tick.set()

    def snapshot(self) -> list:
        with self.lock:
            return list(self.records)


def run(args: argparse.Namespace) -> int:
    from lasp.shared.clock import ClockError, measure_offset
    from lasp.shared.data.errors import DatasetError
    from lasp.shared.data.reader import Dataset
    from lasp.shared.scoring.runlog import RunLogWriter
    from lasp.shared.transport import Subscription

    if not args.data:
        log.error("no dataroot: pass --data or set LASP_DATA")
        return 2
    try:
        ds = Dataset(args.data, args.version)
    except DatasetError as exc:
        log.error("%s", exc)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    import zenoh

    with service(args, "scorer") as rt, RunLogWriter(out / "run.log") as writer:
        bus = rt.bus
        writer.append_meta(
            {
                "run": args.run,
                "dataroot": str(Path(args.data).resolve()),
                "grace_ms": args.grace_ms,
                "detector_label": args.detector_label,
                "started_wall_us": time.time_ns() // 1000,
            }
        )
        rec = _Recorder(rt, writer)
        t = bus.topics
        for key in (t.ticks, t.detections(), t.stream(), t.control):
            Subscription(bus, key, zenoh.handlers.FifoChannel(8192), rec.on_sample)
        alive = bus.watch_alive()
        gauges = _LiveGauges(rt)

        def clock_offset() -> None:
            rec.first_tick.wait()
            try:
                off = measure_offset(bus, args.run)
                writer.append_meta(
                    {"clock_offset_us": off.offset_us, "clock_delay_us": off.delay_us}
                )
                log.info(
                    "clock offset to the replayer %d us (delay %d us)", off.offset_us, off.delay_us
                )
            except ClockError as exc:
                log.warning("no clock offset: %s (assuming 0)", exc)

        threading.Thread(target=clock_offset, daemon=True).start()
        log.info("scoring run %s into %s", args.run, out)
        last_live = time.monotonic()
        replayer_seen = False
        while not rt.stop.is_set() and not rec.replayer_done.wait(0.25):
            if args.live_every > 0 and time.monotonic() - last_live > args.live_every:
                gauges.update(rec.snapshot(), ds, args.grace_ms)
                last_live = time.monotonic()
            up = "replayer" in alive.alive
            if replayer_seen and not up:
                # it died without its end of stream: score what arrived rather than wait forever
                log.warning("the replayer vanished before its end of stream; scoring what arrived")
                writer.append_meta({"replayer_vanished": True})
                break
            replayer_seen |= up
        if rec.replayer_done.is_set() or replayer_seen:
            _await_finish(rec, alive, args.finish_timeout, rt.stop)
        writer.append_meta({"finished": sorted(rec.finished), "alive_at_end": sorted(alive.alive)})
        alive.close()
        writer.sync()
        from lasp.shared.scoring.run import score_and_report

        report = score_and_report(out / "run.log", ds, args.grace_ms, out)
        gauges.set_final(report)
        from lasp.shared.scoring.report import format_table

        print(format_table(report), flush=True)
        log.info("report written to %s", out / "report.md")
        time.sleep(0.2)
    return 0


def _await_finish(rec: _Recorder, alive, timeout: float, stop: threading.Event) -> None:
    """Wait for every producer still alive to send its end of stream (or vanish)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not stop.is_set():
        pending = {p for p in rec.producers if p not in rec.finished and p in alive.alive}
        if not pending:
            return
        time.sleep(0.1)
    log.warning(
        "finish timeout: still waiting for %s",
        sorted(p for p in rec.producers if p not in rec.finished),
    )


class _LiveGauges:
    def __init__(self, rt) -> None:
        tm = rt.telemetry
        self.map = tm.gauge("lasp_scorer_online_map", "Online mAP so far", ["method"])
        self.nds = tm.gauge("lasp_scorer_online_nds", "Online NDS so far", ["method"])
        self.offline = tm.gauge("lasp_scorer_offline_map", "Offline mAP so far", ["worker"])
        self.queries = tm.gauge("lasp_scorer_queries", "Query times seen so far")
        self.drop = tm.gauge("lasp_scorer_drop_rate", "Frames the worker never took", ["worker"])

    def update(self, records: list, ds, grace_ms: float) -> None:
        from lasp.shared.scoring.records import parse_records
        from lasp.shared.scoring.score import score_run

        try:
            self.set_final(score_run(parse_records(records), ds, grace_ms, with_age_bins=False))
        except Exception:  # a live score must never stop the scorer
            log.exception("live scoring failed")

    def set_final(self, report: RunReport) -> None:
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
