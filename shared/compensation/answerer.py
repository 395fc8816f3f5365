"""A compensator service's logic: take detections, answer every tick at once.

No bus here: `on_detections` and `on_tick` are fed by the service's node loop
and `on_tick` returns the :class:`Stream` answer to publish. The state is reset
at every scene change; detections of another scene, older than the state's, or
invalid are refused and counted by reason.
"""

from __future__ import annotations

import logging
import time

from ..clock import now_us
from ..messages import NONE, Detections, Stream, Tick
from ..telemetry import Telemetry
from .base import Compensator

log = logging.getLogger("lasp.services.compensator")

DROP_REASONS = ("other_scene", "older", "invalid")


class Answerer:
    """One method's state across a run, with its counts and metrics."""

    def __init__(self, method: str, comp: Compensator, telemetry: Telemetry) -> None:
        self.method, self.comp = method, comp
        self.scene: str | None = None
        self.source: tuple[int, int, str] | None = None  # (t0, seq, worker) of the state
        self.answered = 0
        self.taken = 0
        self.dropped = dict.fromkeys(DROP_REASONS, 0)
        tm = telemetry
        self._answer_time = tm.histogram(
            "lasp_compensator_answer_seconds", "Time from tick receipt to answer sent")
        self._ticks = tm.counter("lasp_compensator_ticks_total", "Ticks answered")
        self._updates = tm.counter("lasp_compensator_updates_total", "Detections taken")
        self._dropped = tm.counter(
            "lasp_compensator_dropped_total",
            "Detections refused (other scene, older, or invalid)", ["reason"])
        self._age = tm.histogram("lasp_compensator_detection_age_seconds",
                                 "Data-time age of the detections an answer is built from")
        # trackers (Kalman) say how many objects they hold: a run whose track count
        # climbs without bound is associating badly, which its mAP shows only at the end
        self._tracks = (tm.gauge("lasp_compensator_tracks", "Tracks the compensator holds")
                        if hasattr(comp, "num_tracks") else None)

    def _drop(self, reason: str) -> None:
        self.dropped[reason] += 1
        self._dropped.labels(reason=reason).inc()

    def on_detections(self, det: Detections) -> None:
        """Take a detector result into the state (or refuse it, counted)."""
        if det.scene != self.scene:
            self._drop("other_scene")
            return
        stale_before = self.comp.stale_updates
        try:
            self.comp.update(det.boxes, det.t0)
        except ValueError as exc:
            self._drop("invalid")
            log.warning("detections %s/%d refused: %s", det.worker, det.seq, exc)
            return
        if self.comp.stale_updates != stale_before:
            self._drop("older")
            return
        self.source = (det.t0, det.seq, det.worker)
        self.taken += 1
        self._updates.inc()
        if self._tracks is not None:
            self._tracks.set(self.comp.num_tracks)

    def on_tick(self, tick: Tick) -> Stream:
        """The answer for this tick's query time, from the state as it is now."""
        start = time.perf_counter()
        if tick.scene != self.scene:
            self.comp.reset()
            self.scene, self.source = tick.scene, None
        boxes = self.comp.predict(tick.t)
        t0, seq, worker = self.source if self.source is not None else (NONE, NONE, "")
        out = Stream(method=self.method, scene=tick.scene, index=tick.index, t=tick.t,
                     wall=now_us(), boxes=boxes, t0=t0, seq=seq, worker=worker)
        self._answer_time.observe(time.perf_counter() - start)
        self._ticks.inc()
        self.answered += 1
        if self.source is not None:
            self._age.observe((tick.t - t0) / 1e6)
        return out

    def counts(self) -> dict[str, int]:
        """What the end of stream reports."""
        return {"ticks": self.answered, "taken": self.taken,
                **{f"dropped_{k}": v for k, v in self.dropped.items()}}
