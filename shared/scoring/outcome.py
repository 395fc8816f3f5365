"""A run's outcome: complete, partial (with every reason) or failed
(docs/architecture.md#8-how-a-run-ends).

Only a complete run has an exit code of 0 and a plain results table. Partial means
the numbers stand but something was lost or someone was gone: the replayer ended
without its end of stream, a service was gone or stalled mid-run, a producer never
sent its end of stream, ticks or detections never reached the scorer. Failed means
there is nothing to score (no query, no ground truth, or no detection at all).
"""

from __future__ import annotations

from ..contract import REPLAYER, compensator_name
from .outages import Outage, missed_detections, missed_ticks
from .records import STARTED, RunData, finished_senders, replayer_counts, source_of

COMPLETE, PARTIAL, FAILED = "complete", "partial", "failed"


def run_outcome(run: RunData, outages: list[Outage], error: str | None,
                methods: list[str]) -> dict:
    """{"status": ..., "reasons": [...]} of one run (reasons in a stable order)."""
    if error is not None:
        return {"status": FAILED, "reasons": [error]}
    if not run.detections:
        return {"status": FAILED, "reasons": ["no detections reached the scorer"]}
    reasons: list[str] = []
    eos = finished_senders(run)
    if REPLAYER not in eos:
        reasons.append("the replayer ended without its end of stream"
                       + (" (it vanished)" if run.meta.get("replayer_vanished") else ""))
    notes: list[str] = []
    for o in outages:
        back = "never came back" if o.end_us is None else \
            f"{(o.end_us - o.start_us) / 1e6:.1f} s"
        line = (f"{o.service} {o.kind} ({back}; {o.ticks_missed} ticks, "
                f"{o.detections_missed} detections missed)")
        # A stall is a long gap between results: a hung worker, or one slow frame. It is
        # shown, but only a lost token (or what went missing) makes the run partial.
        (notes if o.kind == "stalled" else reasons).append(line)
    producers = {d.worker for _, d in run.detections} | {compensator_name(m) for m in methods}
    unfinished = sorted(p for p in producers if p not in eos)
    if unfinished and REPLAYER in eos:
        reasons.append(f"no end of stream from {', '.join(unfinished)}")
    counts = replayer_counts(run) or {}
    if int(counts.get("sim_dropped", 0)) > 0:  # the simulated clock went on without someone
        why = next((c.reason for _, c in run.controls
                    if c.op == "end_of_stream" and c.sender == REPLAYER), "")
        reasons.append(f"the simulated clock's {why or 'barrier dropped members'}")
    # repeats count as received: a looped playback plays the same ticks again
    lost_ticks = max(int(counts.get("ticks", 0)) - run.tick_records, len(missed_ticks(run)))
    if lost_ticks > 0:
        reasons.append(f"{lost_ticks} ticks never reached the scorer")
    lost_dets = max(_unreceived_detections(run), len(missed_detections(run)))
    if lost_dets > 0:
        reasons.append(f"{lost_dets} detections never reached the scorer")
    out: dict = {"status": PARTIAL if reasons else COMPLETE, "reasons": reasons}
    if notes:
        out["notes"] = notes
    return out


def _unreceived_detections(run: RunData) -> int:
    """Results a worker says it sent (its end of stream) that the log does not hold; the
    end of stream speaks for the run of the worker that sent it (`started_us`)."""
    got: dict[tuple[str, int], set[int]] = {}
    for _, d in run.detections:
        got.setdefault(source_of(d), set()).add(d.seq)
    lost = 0
    for _, c in run.controls:
        source = (c.sender, int(c.counts.get(STARTED, 0)))
        if c.op == "end_of_stream" and "processed" in c.counts and source in got:
            lost += max(0, int(c.counts["processed"]) - len(got[source]))
    return lost
