"""When each service was gone or stalled during a run, and what the scorer missed meanwhile.

Two sources, both in the run log so re-scoring finds the same outages:
- liveliness: the scorer logs every token coming and going (`ALIVE_TOPIC` records);
  a service gone between the first tick and the replayer's end of stream is an
  outage until its token is back (or to the end: it never came back); when the
  scorer's own token goes too, it lost its router, and the services that went with
  it are one outage of the "router link";
- progress: a worker whose results stop arriving while ticks still flow is stalled
  (a hung process can keep its token for up to a link lease).
Missed messages are found from gaps in the sequence numbers (tick indices per
scene, detection `seq` per worker); each missing one gets a receive time
interpolated from its neighbours, which places it in an outage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..contract import REPLAYER, SCORER
from .records import RunData, source_of

STALL_MIN_S = 2.0  # a result gap shorter than this is never a stall
STALL_FACTOR = 8.0  # ... nor one shorter than this many median gaps
LINK_SLACK_US = 500_000  # tokens that vanish and return this close together went with one link


@dataclass(frozen=True)
class Outage:
    service: str
    kind: str  # "gone" (liveliness) or "stalled" (no results while ticks flowed)
    start_us: int  # scorer clock
    end_us: int | None  # None: not back by the end of the run
    ticks_missed: int = 0
    detections_missed: int = 0

    def to_dict(self, origin_us: int) -> dict:
        return {
            "service": self.service,
            "kind": self.kind,
            "start_s": round((self.start_us - origin_us) / 1e6, 3),
            "end_s": None if self.end_us is None else round((self.end_us - origin_us) / 1e6, 3),
            "duration_s": None if self.end_us is None
            else round((self.end_us - self.start_us) / 1e6, 3),
            "ticks_missed": self.ticks_missed,
            "detections_missed": self.detections_missed,
        }


def run_span(run: RunData) -> tuple[int, int] | None:
    """(first tick received, the replayer's end of stream or else the last tick), scorer clock."""
    if not run.ticks:
        return None
    start = min(r for r, _ in run.ticks)
    eos = [r for r, c in run.controls if c.op == "end_of_stream" and c.sender == REPLAYER]
    end = min(eos) if eos else max(r for r, _ in run.ticks)
    return start, end


def gone_intervals(run: RunData, span: tuple[int, int]) -> list[tuple[str, int, int | None]]:
    """Per service, the intervals its token was gone inside the run's span."""
    start, end = span
    out: list[tuple[str, int, int | None]] = []
    down: dict[str, int] = {}
    for wall, service, up in sorted(run.alive, key=lambda e: e[0]):
        if not up and start <= wall < end:
            down.setdefault(service, wall)
        elif up and service in down:
            out.append((service, down.pop(service), wall))
    out += [(s, w, None) for s, w in down.items()]
    return sorted(out, key=lambda o: (o[1], o[0]))


LINK = "router link"  # the scorer's own token went: everyone vanished with its link


def merge_link_losses(gone: list[tuple[str, int, int | None]]
                      ) -> list[tuple[str, int, int | None]]:
    """When the scorer saw its own token go, it lost the router (a restart, a network cut):
    the services that vanished with it are one outage of the link, not one each."""
    own = [(a, b) for s, a, b in gone if s == SCORER]
    if not own:
        return gone
    out = [(LINK, a, b) for a, b in own]
    for service, a, b in gone:
        if service == SCORER:
            continue
        if not any(abs(a - la) <= LINK_SLACK_US and _ends_near(b, lb) for la, lb in own):
            out.append((service, a, b))
    return sorted(out, key=lambda o: (o[1], o[0]))


def _ends_near(b: int | None, lb: int | None) -> bool:
    if b is None or lb is None:
        return b is None and lb is None
    return abs(b - lb) <= LINK_SLACK_US


def stalled_intervals(run: RunData, span: tuple[int, int]) -> list[tuple[str, int, int]]:
    """Per worker, result gaps much longer than usual while ticks kept arriving."""
    ticks = np.sort(np.array([r for r, _ in run.ticks], np.int64))
    out = []
    for worker, recv in _by_worker(run).items():
        if len(recv) < 3:
            continue
        gaps = np.diff(recv)
        limit = max(STALL_MIN_S * 1e6, STALL_FACTOR * float(np.median(gaps)))
        for i in np.flatnonzero(gaps > limit):
            a, b = int(recv[i]), int(recv[i + 1])
            inside = np.count_nonzero((ticks > a) & (ticks < b))
            if inside and span[0] <= a < span[1]:
                out.append((worker, a, b))
    return out


def _by_worker(run: RunData) -> dict[str, np.ndarray]:
    per: dict[str, list[int]] = {}
    for r, d in run.detections:
        per.setdefault(d.worker, []).append(r)
    return {w: np.sort(np.asarray(v, np.int64)) for w, v in per.items()}


def missing_times(seq: np.ndarray, recv: np.ndarray) -> np.ndarray:
    """Interpolated receive times of the sequence numbers missing between the first and the
    last received one (`seq` sorted and unique, `recv` their receive times)."""
    if len(seq) < 2:
        return np.zeros(0, np.int64)
    full = np.arange(seq[0], seq[-1] + 1)
    missing = np.setdiff1d(full, seq, assume_unique=True)
    return np.interp(missing, seq, recv).astype(np.int64)


def _gaps(items: list[tuple[object, int, int]]) -> np.ndarray:
    """Interpolated receive times of the sequence numbers missing per stream, from
    (stream, sequence number, receive time) triples (the first receipt of each counts)."""
    per: dict[object, dict[int, int]] = {}
    for stream, seq, recv in items:
        per.setdefault(stream, {}).setdefault(seq, recv)
    parts = [missing_times(np.array(sorted(d)), np.array([d[k] for k in sorted(d)]))
             for d in per.values()]
    return np.concatenate(parts) if parts else np.zeros(0, np.int64)


def missed_ticks(run: RunData) -> np.ndarray:
    """Estimated receive times of the ticks missing inside each scene's received range."""
    return _gaps([(t.scene, t.index, r) for r, t in run.ticks])


def missed_detections(run: RunData) -> np.ndarray:
    """Estimated receive times of the detections missing between received ones (per run of
    each worker: a restarted one numbers its results from 0 again)."""
    return _gaps([(source_of(d), d.seq, r) for r, d in run.detections])


def find_outages(run: RunData) -> list[Outage]:
    """Every outage of the run, in time order, with what went missing during it."""
    span = run_span(run)
    if span is None:
        return []
    ticks_gone, dets_gone = missed_ticks(run), missed_detections(run)
    end = span[1]
    out = []
    for service, kind, a, b in (
        *((s, "gone", a, b) for s, a, b in merge_link_losses(gone_intervals(run, span))),
        *((s, "stalled", a, b) for s, a, b in stalled_intervals(run, span)),
    ):
        hi = end if b is None else b
        out.append(Outage(
            service, kind, a, b,
            ticks_missed=int(np.count_nonzero((ticks_gone >= a) & (ticks_gone <= hi))),
            detections_missed=int(np.count_nonzero((dets_gone >= a) & (dets_gone <= hi))),
        ))
    return sorted(out, key=lambda o: (o.start_us, o.service))
