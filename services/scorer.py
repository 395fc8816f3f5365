"""`lasp serve scorer`: logs every message it receives, scores the run, writes the report.

Ground truth comes from the dataroot, never from the bus. Its event loop appends
each received payload, as it came, to the durable run log first (`<out>/run.log`),
so `lasp score --log` gives the same numbers. While the run plays,
Prometheus gauges show the online mAP/NDS per method; after the replayer's end
of stream (or once it has been gone past `--upstream-timeout`) the scorer waits
for the workers and compensators still alive to finish, then scores the log and
writes report.json/.md and plots (shared/scoring/ holds the logic). Its exit code
is the run's outcome: 0 complete, 3 partial, 4 failed (nothing to score).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

from lasp.shared.contract import SCORER
from lasp.shared.data.errors import DatasetError
from lasp.shared.data.reader import Dataset
from lasp.shared.node import Event, Node, NodeConfig, NodeFactory, node_spec
from lasp.shared.scoring.live import LiveGauges
from lasp.shared.scoring.outcome import COMPLETE, FAILED, PARTIAL
from lasp.shared.scoring.recorder import Recorder
from lasp.shared.scoring.report import format_table, outcome_lines
from lasp.shared.scoring.run import score_and_report
from lasp.shared.scoring.runlog import RunLogWriter
from lasp.shared.settings import FINISH_TIMEOUT, SETTINGS

log = logging.getLogger("lasp.services.scorer")

SPEC = node_spec("scorer", subscribes=("ticks", "detections", "stream", "clock"))
RECORDED = ("ticks", "detections", "stream", "control")
EXIT_CODES = {COMPLETE: 0, PARTIAL: 3, FAILED: 4}  # the run's outcome is the exit code


@dataclass(frozen=True)
class Config:
    """What the scorer scores and where it writes: its command line (shared/settings.py)."""

    data: str | None = None  # the dataroot: ground truth comes from it, never from the bus
    version: str | None = None  # its table folder
    out: str = SETTINGS["LASP_OUT"].initial  # the run folder: run.log and the report
    grace_ms: float = SETTINGS["LASP_GRACE_MS"].initial
    finish_timeout: float = FINISH_TIMEOUT.initial  # s after end of stream for live services
    live_every: float = SETTINGS["LASP_LIVE_EVERY"].initial  # s between live scores, 0 = off
    detector_label: str = SETTINGS["LASP_DETECTOR_LABEL"].initial  # written in the report
    node: NodeConfig = field(default_factory=NodeConfig)


def run(cfg: Config, node_class: NodeFactory = Node) -> int:
    """Log, score and report the run; its outcome is the exit code
    (`node_class`: a fake node in tests, tests/helpers/fake_node.py)."""
    if not cfg.data:
        log.error("no dataroot: pass --data or set LASP_DATA")
        return 2
    try:
        ds = Dataset(cfg.data, cfg.version)
    except DatasetError as exc:
        log.error("%s", exc)
        return 2
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    with (node_class(cfg.node, SCORER, SPEC) as node,
          RunLogWriter(out / "run.log") as writer):
        writer.append_meta({"run": cfg.node.run, "dataroot": str(Path(cfg.data).resolve()),
                            "grace_ms": cfg.grace_ms, "detector_label": cfg.detector_label,
                            "started_wall_us": time.time_ns() // 1000})
        rec = Recorder(writer, node.telemetry, on_first_tick=lambda: node.measure_clock_offset(
            lambda c: writer.append_meta({"clock_offset_us": c.offset_us,
                                          "clock_delay_us": c.delay_us})))
        for fam in RECORDED:
            node.record(fam)
        node.on_alive(rec.on_alive)  # logged as the watcher sees it: outages are timed by it
        gauges = LiveGauges(node.telemetry)
        gauges.start(cfg.live_every, out / "run.log", cfg.data, cfg.version, cfg.grace_ms)
        log.info("scoring run %s into %s", cfg.node.run, out)
        for ev in node.events():  # until the replayer's end of stream (or its loss)
            _record(rec, ev)
        gauges.stop()
        if node.lost.is_set():
            log.warning("the replayer vanished before its end of stream; scoring what arrived")
            writer.append_meta({"replayer_vanished": True})
        if not node.stop.is_set():
            _await_finish(node, rec, cfg.finish_timeout)
        for ev in node.backlog():  # arrived before a stop: logged all the same
            _record(rec, ev)
        alive = sorted(node.alive.alive) if node.alive else []
        writer.append_meta({"finished": sorted(rec.finished), "alive_at_end": alive,
                            "received": dict(rec.received)})
        writer.sync()
        report = score_and_report(out / "run.log", ds, cfg.grace_ms, out)
        gauges.set_from(report)
        print("\n".join(outcome_lines(report)), flush=True)
        if report.status != FAILED:  # a table of nothing is not printed
            print(format_table(report), flush=True)
        log.info("report written to %s (%s)", out / "report.md", report.status)
    return EXIT_CODES[report.status]


def _record(rec: Recorder, ev: Event) -> None:
    """Every payload into the run log first, as it came (node.record: a Raw)."""
    rec.on_sample(ev.message.key, ev.message.payload, ev.arrival_us)


def _await_finish(node: Node, rec: Recorder, timeout: float) -> None:
    """Go on logging until every producer still alive has sent its end of stream (or
    vanished: a liveliness change wakes the loop), at most `timeout` seconds."""

    def finished() -> bool:
        return not rec.pending(node.alive.alive if node.alive else frozenset())

    for ev in node.events(drain_s=timeout, done=finished):
        _record(rec, ev)
    if not finished():
        log.warning("finish timeout: still waiting for %s",
                    sorted(p for p in rec.producers if p not in rec.finished))
