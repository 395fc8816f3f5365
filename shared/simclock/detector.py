"""The detector worker on the simulated clock: busy in virtual time, latest frame wins.

At the end of each round at virtual time V (a round hook, shared/simclock/member.py):

* a result that is due (its V + L reached) is published, and the worker is free;
* a free worker takes the newest frame it has received (latest wins, as on the wall
  clock: frames replaced while it was busy are never seen, and the index gaps count
  them as dropped), runs the plugin on it at once, and holds the result until V + L;
* it asks to be woken at V + L.

The latency L of a frame is either a draw from the latency profile (`--sim-latency
profile`: the worker's own seeded generator, the very draws the wall clock pads to, the
plugin's compute time ignored) or the plugin's measured compute time times a factor
(`--sim-latency measured`, `--sim-factor`; not reproducible to the byte, since compute
time is not). With no profile, the measured time is all there is.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING

from ..clock import now_us
from ..compute.process import ComputeProcessDied
from ..messages import Detections

if TYPE_CHECKING:
    from ..bus import Sender
    from ..detectors.worker import DetectionWorker
    from ..node import Event, Node

log = logging.getLogger("lasp.services.detector")


def latency_of(worker: DetectionWorker, source: str, factor: float) -> Callable[[float], int]:
    """µs of virtual latency for a frame from its compute seconds."""
    profile = worker.profile
    if source == "profile" and profile is not None:
        return lambda _compute_s: int(profile.sample_ms(worker.rng) * 1e3)
    return lambda compute_s: round(compute_s * factor * 1e6)


class SimDetector:
    """One worker's state between rounds: the newest frame, the result in flight."""

    def __init__(self, worker: DetectionWorker, out: Sender, source: str,
                 factor: float) -> None:
        self.worker, self.out, self.source = worker, out, source
        self.latency = latency_of(worker, source, factor)
        self.newest: Event | None = None
        self.pending: Detections | None = None  # computed, due at its w_end
        self.info = {"clock": "sim", "sim_latency": source if worker.profile else "measured",
                     "sim_factor": factor, "seed": worker.seed}

    def on_frame(self, ev: Event) -> None:
        self.newest = ev  # latest wins

    def at_round(self, at: int) -> int | None:
        """Publish what is due, take the newest frame if free; when to be woken next."""
        if self.pending is not None and self.pending.w_end <= at:
            self.out.put(self.pending)
            self.pending = None
        if self.pending is None and self.newest is not None:
            ev, self.newest = self.newest, None
            got = self.worker.process(ev.message, ev.arrival_us, latency=self.latency,
                                      extra_info=self.info)
            if got is not None:
                det = got[0]
                if det.w_end <= at:
                    self.out.put(det)
                else:
                    self.pending = det
        return self.pending.w_end if self.pending is not None else None


def run_sim_detector(node: Node, worker: DetectionWorker, out: Sender, source: str,
                     factor: float) -> int:
    """The detector service's loop on the simulated clock (exit code as run()'s)."""
    sim = SimDetector(worker, out, source, factor)
    worker.frames.started_us = now_us()  # made before the node's virtual clock: restamp
    sim_member = node.sim
    assert sim_member is not None
    sim_member.on_round(sim.at_round)
    try:
        for ev in node.events():
            if ev.family == "frames":
                sim.on_frame(ev)
    except ComputeProcessDied as exc:  # no plugin left to run frames on
        log.error("%s: the detector stops", exc)
        return 1
    node.finish(worker.counts())
    log.info("done (simulated clock, latency %s): %d frames processed, %d dropped",
             sim.info["sim_latency"], worker.frames.processed, worker.frames.dropped)
    return 0
