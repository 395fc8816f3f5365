"""Did every detection that reached the scorer make it into the report? Three counts side by
side: the live scorer's own, as they arrived (the report's `log.received`, from the meta the
scorer appends last); the detection records in the run log; the results the report scores
(its workers' `frames_processed`).

A fault test needs exactly this: a restarted worker, a router gone and back, a link cut may
cost messages on the way (the report counts those as missed), but what arrived must not
vanish between the scorer's socket and the report. Re-delivered samples (byte for byte the
same payload) are no loss; they are counted apart. Nothing here reuses the scoring's own
rule for repeats, so a wrong rule there shows up as a loss.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from ..messages import Detections, MessageError, decode
from .records import ALIVE_TOPIC
from .runlog import META_TOPIC, iter_log


@dataclass(frozen=True)
class DetectionLedger:
    """The detections of one run, counted three ways."""

    received: int | None  # by the live scorer as they arrived; None: the log does not say
    logged: int  # valid detection records in the run log
    repeats: int  # of those, byte-identical copies of an earlier one
    counted: int  # results the report holds (sum of its workers' frames_processed)

    @property
    def lost(self) -> int:
        """Detections that reached the scorer (or, with no count of its own, the log) and
        are missing from the report."""
        reached = self.logged if self.received is None else self.received
        return reached - self.repeats - self.counted

    def to_dict(self) -> dict:
        return {"received": self.received, "logged": self.logged, "repeats": self.repeats,
                "counted": self.counted, "lost": self.lost}


def detection_ledger(log_path: str | Path, report: dict) -> DetectionLedger:
    """The ledger of the run whose log is `log_path` and whose report.json is `report`."""
    logged, seen = 0, set()
    for rec in iter_log(log_path):
        if rec.topic in (META_TOPIC, ALIVE_TOPIC):
            continue
        try:
            msg = decode(rec.payload)
        except MessageError:
            continue  # malformed: the report counts it under `malformed`, never as a result
        if isinstance(msg, Detections):
            logged += 1
            seen.add(hashlib.blake2b(rec.payload, digest_size=16).digest())
    by_kind = (report.get("log") or {}).get("received")
    received = None if by_kind is None else int(by_kind.get("detections", 0))
    counted = sum(int(w.get("frames_processed", 0)) for w in (report.get("workers") or {}).values())
    return DetectionLedger(received=received, logged=logged, repeats=logged - len(seen),
                           counted=counted)
