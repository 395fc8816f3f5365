"""`lasp serve compensator --method M`: answers every tick at once from the latest detections.

Detections update the method's state as they arrive; each tick is answered with
`predict(t_query)` and published on `lasp/<run>/stream/<method>`. State is reset
at every scene change; detections of a scene no longer playing are dropped and
counted. After the replayer's end of stream it drains and sends its own.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
import time

from .common import add_common_arguments, service

log = logging.getLogger("lasp.services.compensator")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p)
    p.add_argument(
        "--method",
        default=os.environ.get("LASP_METHOD"),
        required=False,
        help="zero-hold, constant-velocity, kalman or trajectory (env LASP_METHOD)",
    )
    p.add_argument(
        "--worker",
        default=os.environ.get("LASP_WORKER", "*"),
        help="detector worker to follow (default: any)",
    )
    p.add_argument("--name", default=None, help="service name (default compensator-<method>)")
    p.add_argument(
        "--drain", type=float, default=1.0, help="seconds to keep answering after end of stream"
    )


class _Answerer:
    """The compensator's state and its two event handlers (called from two threads)."""

    def __init__(self, rt, method: str, comp) -> None:
        from lasp.shared.messages import Stream

        self.Stream = Stream
        self.rt, self.method, self.comp = rt, method, comp
        self.lock = threading.Lock()
        self.scene: str | None = None
        self.source: tuple[int, int, str] | None = None  # (t0, seq, worker) of the state
        self.out = rt.bus.publisher(rt.bus.topics.stream(method))
        tm = rt.telemetry
        self.answer_time = tm.histogram(
            "lasp_compensator_answer_seconds", "Time from tick receipt to answer sent"
        )
        self.ticks = tm.counter("lasp_compensator_ticks_total", "Ticks answered")
        self.answered = 0
        self.updates = tm.counter("lasp_compensator_updates_total", "Detections taken")
        self.dropped = tm.counter(
            "lasp_compensator_dropped_total",
            "Detections refused (other scene, older, or invalid)",
            ["reason"],
        )
        self.age = tm.histogram(
            "lasp_compensator_detection_age_seconds",
            "Data-time age of the detections an answer is built from",
        )

    def on_detections(self, det) -> None:
        with self.lock:
            if det.scene != self.scene:
                self.dropped.labels(reason="other_scene").inc()
                return
            if self.source is not None and det.t0 < self.source[0]:
                self.dropped.labels(reason="older").inc()
                return
            try:
                self.comp.update(det.boxes, det.t0)
            except ValueError as exc:
                self.dropped.labels(reason="invalid").inc()
                log.warning("detections %s/%d refused: %s", det.worker, det.seq, exc)
                return
            self.source = (det.t0, det.seq, det.worker)
            self.updates.inc()

    def on_tick(self, tick) -> None:
        from lasp.shared.clock import now_us
        from lasp.shared.messages import NONE

        start = time.perf_counter()
        with self.lock:
            if tick.scene != self.scene:
                self.comp.reset()
                self.scene, self.source = tick.scene, None
            boxes = self.comp.predict(tick.t)
            src = self.source
        t0, seq, worker = src if src is not None else (NONE, NONE, "")
        self.out.put(
            self.Stream(
                method=self.method,
                scene=tick.scene,
                index=tick.index,
                t=tick.t,
                wall=now_us(),
                boxes=boxes,
                t0=t0,
                seq=seq,
                worker=worker,
            )
        )
        self.answer_time.observe(time.perf_counter() - start)
        self.ticks.inc()
        self.answered += 1
        if src is not None:
            self.age.observe((tick.t - t0) / 1e6)


def run(args: argparse.Namespace) -> int:
    from lasp.shared.clock import now_us
    from lasp.shared.compensation import available_methods, make_compensator
    from lasp.shared.messages import Control

    if args.method not in available_methods():
        log.error("--method must be one of %s, got %r", ", ".join(available_methods()), args.method)
        return 2
    name = args.name or f"compensator-{args.method}"
    with service(args, name) as rt:
        bus = rt.bus
        ans = _Answerer(rt, args.method, make_compensator(args.method))
        ended = threading.Event()

        def on_control(c) -> None:
            if c.op == "shutdown" or (c.op == "end_of_stream" and c.sender == "replayer"):
                ended.set()

        bus.on(bus.topics.detections(args.worker), ans.on_detections)
        bus.on(bus.topics.ticks, ans.on_tick)
        bus.on(bus.topics.control, on_control)
        log.info("%s answering ticks from detections of %s", args.method, args.worker)
        while not (ended.is_set() or rt.stop.is_set()):
            ended.wait(0.2)
        if ended.is_set():
            time.sleep(args.drain)
        bus.publish(
            bus.topics.control,
            Control(op="end_of_stream", sender=name, wall=now_us(), counts={"ticks": ans.answered}),
        )
        time.sleep(0.2)
    return 0
