"""The result of scoring a run, typed; `to_dict()` is exactly what report.json holds.

report.json is read by people, `lasp bench`, experiments and CI, so its keys, their
order and their values stay as they were when the scorer built a dict: keys that
belong to a stage the scoring did not reach (an error stopped it) are left out, not
written as null.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class LogSummary:
    """Where a report came from: the log file and what the run said about its own end."""

    path: str
    records: int
    torn_tail_bytes: int
    controls: list[dict]  # every Control message: {"op", "sender", "counts"}
    finished: list[str] | None  # services that sent their end of stream
    alive_at_end: list[str] | None  # services alive when the scorer stopped waiting
    skipped: int = 0  # damaged stretches of the log skipped (each up to the next valid record)
    skipped_bytes: int = 0
    skipped_offsets: list[int] = field(default_factory=list)  # byte offsets, the first 20
    # what the live scorer counted as it arrived, per kind (None: the log does not say)
    received: dict[str, int] | None = None

    def to_dict(self) -> dict:
        log = {
            "path": self.path,
            "records": self.records,
            "torn_tail_bytes": self.torn_tail_bytes,
            "skipped": self.skipped,
            "skipped_bytes": self.skipped_bytes,
            "skipped_offsets": self.skipped_offsets,
        }
        if self.received is not None:
            log["received"] = self.received
        return {
            "log": log,
            "controls": self.controls,
            "finished": self.finished,
            "alive_at_end": self.alive_at_end,
        }


@dataclass(frozen=True)
class RunReport:
    """Per-method online and offline metrics and latency figures of one run.

    `scorer_clock_offset_us` and `classes` are None when the log held no query (nothing
    was scored); `error` says why scoring stopped, and then the fields after it are unset.
    Per-method and per-worker entries are the report.json dicts.
    """

    run: str | None
    grace_ms: float
    queries: int
    detector: str | None
    malformed: dict[str, int]
    duplicates: int
    methods: dict[str, dict] = field(default_factory=dict)
    workers: dict[str, dict] = field(default_factory=dict)
    scorer_clock_offset_us: int | None = None
    classes: list[str] | None = None
    error: str | None = None
    played_s: float | None = None
    rate: float = 1.0  # playback rate: data time per wall time (time dilation = 1 / rate)
    rate_by_scene: dict[str, float] | None = None  # only where the scenes' rates differ
    replayer: dict | None = None  # the replayer's end-of-stream counts
    offline: dict[str, dict] = field(default_factory=dict)  # worker -> metrics
    trajectory: dict | None = None
    ground_truth_missing: int = 0
    outages: list[dict] = field(default_factory=list)  # Outage.to_dict(), seconds from 1st tick
    outcome: dict = field(default_factory=dict)  # {"status": complete|partial|failed, "reasons"}
    source: LogSummary | None = None  # set by score_and_report, not by score_run
    # a run on the simulated clock: its mode, latency source, factor and seed (None: wall)
    clock: dict | None = None

    @property
    def status(self) -> str:
        return str(self.outcome.get("status", "failed"))

    def to_dict(self) -> dict:
        """The report.json document (same keys, order and values as ever)."""
        d: dict = {
            "run": self.run,
            "grace_ms": self.grace_ms,
            "queries": self.queries,
            "detector": self.detector,
            "malformed": self.malformed,
            "duplicates": self.duplicates,
            "methods": self.methods,
            "workers": self.workers,
        }
        if self.scorer_clock_offset_us is not None:
            d["scorer_clock_offset_us"] = self.scorer_clock_offset_us
            d["classes"] = self.classes
        if self.error is not None:
            d["error"] = self.error
        else:
            d |= {
                "played_s": self.played_s,
                "rate": self.rate,
                "time_dilation": 1.0 / self.rate,
            }
            if self.rate_by_scene is not None:
                d["rate_by_scene"] = self.rate_by_scene
            d |= {
                "replayer": self.replayer,
                "offline": self.offline,
                "trajectory": self.trajectory,
                "ground_truth_missing": self.ground_truth_missing,
            }
        if self.clock is not None:
            d["clock"] = self.clock
        d |= {"outages": self.outages, "outcome": self.outcome}
        if self.source is not None:
            d |= self.source.to_dict()
        return d
