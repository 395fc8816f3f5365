"""The decoded run log: what reached the scorer and when, with bad and repeated messages counted.

Scoring is recomputed from this alone, so `lasp score --log` gives the numbers the
live scorer gave. Receive times are the scorer's clock (µs); the deadline rule
(deadlines.py) moves them onto the replayer's.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field

import msgpack

from ..contract import REPLAYER
from ..messages import STARTED, Control, Detections, MessageError, Stream, Tick, decode
from ..topics import family
from .runlog import META_TOPIC, LogRecord, meta_record

ALIVE_TOPIC = "_alive"  # a liveliness change the scorer saw: {"service": str, "up": bool}


@dataclass
class RunData:
    """The decoded log: what arrived, when (scorer clock, us)."""

    meta: dict
    ticks: list[tuple[int, Tick]] = field(default_factory=list)
    detections: list[tuple[int, Detections]] = field(default_factory=list)
    streams: dict[str, list[tuple[int, Stream]]] = field(default_factory=lambda: defaultdict(list))
    controls: list[tuple[int, Control]] = field(default_factory=list)
    malformed: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    duplicates: int = 0
    tick_records: int = 0  # every tick that arrived, repeats included (a looped playback)
    alive: list[tuple[int, str, bool]] = field(default_factory=list)  # (recv, service, up)


def parse_records(records: Iterable[LogRecord]) -> RunData:
    """Decode every logged payload; malformed ones are counted per topic, duplicates dropped.

    One pass (meta records merge as they come), so `records` may stream from the log file.
    """
    run = RunData(meta={})
    seen: set[tuple] = set()
    for rec in records:
        if rec.topic == META_TOPIC:
            meta = meta_record(rec)
            if meta is None:
                run.malformed[META_TOPIC] += 1
            else:
                run.meta |= meta
            continue
        if rec.topic == ALIVE_TOPIC:
            _alive_event(run, rec)
            continue
        try:
            msg = decode(rec.payload)
        except MessageError:
            run.malformed[_malformed_key(rec.topic)] += 1
            continue
        if isinstance(msg, Tick):
            run.tick_records += 1
        key = _identity(msg)
        if key is not None:
            if key in seen:
                run.duplicates += 1
                continue
            seen.add(key)
        if isinstance(msg, Tick):
            run.ticks.append((rec.recv_wall, msg))
        elif isinstance(msg, Detections):
            run.detections.append((rec.recv_wall, msg))
        elif isinstance(msg, Stream):
            run.streams[msg.method].append((rec.recv_wall, msg))
        elif isinstance(msg, Control):
            run.controls.append((rec.recv_wall, msg))
    return run


def _alive_event(run: RunData, rec: LogRecord) -> None:
    try:
        ev = msgpack.unpackb(rec.payload, raw=False)
        run.alive.append((rec.recv_wall, str(ev["service"]), bool(ev["up"])))
    except (ValueError, TypeError, KeyError, msgpack.UnpackException, RecursionError):
        run.malformed[ALIVE_TOPIC] += 1


def _malformed_key(topic: str) -> str:
    """The topic family a malformed payload came on; the whole topic if it is not a lasp one."""
    try:
        return family(topic)
    except ValueError:
        return topic


def source_of(det: Detections) -> tuple[str, int]:
    """Which run of which worker sent `det`: (worker, its process' start wall time, µs).

    A worker numbers its results from 0 in each process (`seq`), so one the engine
    restarted (a killed container, `docker kill`) numbers them again: each run of the
    worker is a stream of its own, or its new results would look like repeats of the
    old ones. Logs from before the stamp existed read as one run (0)."""
    return det.worker, int(det.info.get(STARTED, 0))


def _identity(msg: object) -> tuple | None:
    """What makes a message a repeat (a re-delivered sample), or None if it cannot be one."""
    if isinstance(msg, Tick):
        return ("tick", msg.scene, msg.t)
    if isinstance(msg, Detections):
        return ("det", *source_of(msg), msg.seq)
    if isinstance(msg, Stream):
        return ("stream", msg.method, msg.scene, msg.t)
    return None


def finished_senders(run: RunData) -> set[str]:
    """The services whose end of stream reached the scorer."""
    return {c.sender for _, c in run.controls if c.op == "end_of_stream"}


def replayer_counts(run: RunData) -> dict | None:
    """The replayer's own end-of-stream figures (frames, jitter, achieved period)."""
    for _, c in run.controls:
        if c.op == "end_of_stream" and c.sender == REPLAYER:
            return dict(c.counts)
    return None


def described_detectors(run: RunData) -> str | None:
    """What the workers said they run (Detections.info `description`, else the plugin name)."""
    seen = sorted({str(d.info.get("description") or d.detector) for _, d in run.detections})
    return "; ".join(seen) if seen else None
