"""Score a run log and write its report: what the live scorer does at the end of a run and
what `lasp score --log` does afterwards, so both give the same report."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..data.reader import Dataset
from .records import RunData, parse_records
from .report import write_report
from .run_report import LogSummary, RunReport
from .runlog import LogHealth, iter_log
from .score import score_run


def score_and_report(log_path: Path, ds: Dataset, grace_ms: float, out: Path) -> RunReport:
    """Score the log at `log_path`; write report.json/.md and the plots into `out`.

    The log is decoded as it is read (no list of every raw payload); damaged records
    are skipped and listed in the report's `log` entry.
    """
    health = LogHealth()
    run = parse_records(iter_log(log_path, health))
    source = LogSummary(
        path=str(log_path),
        records=health.records,
        torn_tail_bytes=health.torn_tail_bytes,
        skipped=health.skipped,
        skipped_bytes=health.skipped_bytes,
        skipped_offsets=list(health.offsets),
        controls=[{"op": c.op, "sender": c.sender, "counts": c.counts} for _, c in run.controls],
        finished=run.meta.get("finished"),
        alive_at_end=run.meta.get("alive_at_end"),
        received=run.meta.get("received"),
    )
    report = replace(score_run(run, ds, grace_ms), source=source)
    write_report(report, out, worker_latencies_ms(run))
    return report


def worker_latencies_ms(run: RunData) -> dict[str, np.ndarray]:
    """Per worker, frame receipt to answer sent (ms) of every detection: the latency plot."""
    latencies: dict[str, list[float]] = defaultdict(list)
    for _, d in run.detections:
        latencies[d.worker].append((d.w_end - d.w_recv) / 1e3)
    return {k: np.asarray(v) for k, v in latencies.items()}
