"""`lasp serve detector`: runs a detector plugin on the newest frame whenever it is free.

Frames arrive latest-wins, so while a frame is being processed newer ones replace
each other and only the newest is taken next (the others are counted as dropped).
The worker may be limited to a CPU share (`--cpus`, the kernel's CFS quota, per
compute process by default, with a `--cfs-period-us` period) and/or
padded to a latency drawn from a platform profile (`--profile orin`); the logic is
in shared/detectors/worker.py. Achieved latencies are sent with every result.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from lasp.shared.clock import now_us
from lasp.shared.compute.process import ComputeProcessDied
from lasp.shared.detectors.worker import DetectionWorker, WorkerConfig, profile_of
from lasp.shared.metrics.results_io import ResultsFormatError
from lasp.shared.node import Node, NodeConfig, NodeFactory, node_spec
from lasp.shared.profiles import ProfileError
from lasp.shared.settings import SETTINGS
from lasp.shared.simclock.detector import run_sim_detector

log = logging.getLogger("lasp.services.detector")

SPEC = node_spec("detector", subscribes=("frames", "clock"), publishes=("detections",))


@dataclass(frozen=True)
class Config:
    """What the detector service runs with: its command line (shared/settings.py), typed."""

    worker: WorkerConfig = field(default_factory=WorkerConfig)  # the plugin and its limits
    profile: str = SETTINGS["LASP_PROFILE"].initial  # latency profile to pad to, or none
    # on the simulated clock: where a frame's latency comes from, and the measured factor
    sim_latency: str = SETTINGS["LASP_SIM_LATENCY"].initial
    sim_factor: float = SETTINGS["LASP_SIM_FACTOR"].initial
    node: NodeConfig = field(default_factory=NodeConfig)


def run(cfg: Config, node_class: NodeFactory = Node) -> int:
    """Detect on the newest frame whenever free, until the replayer's end of stream
    (`node_class`: a fake node in tests, tests/helpers/fake_node.py)."""
    try:
        worker = DetectionWorker(cfg.worker, profile_of(cfg.profile))
    except (ValueError, ProfileError, ResultsFormatError, OSError, ComputeProcessDied,
            TimeoutError) as exc:
        log.error("%s", exc)
        return 2
    try:
        with node_class(cfg.node, cfg.worker.name, SPEC) as node:
            tm = node.telemetry
            latency = tm.histogram("lasp_detector_latency_seconds",
                                   "Frame receipt to result sent (achieved)")
            compute = tm.histogram("lasp_detector_compute_seconds", "Time inside the plugin")
            publish = tm.histogram("lasp_detector_publish_seconds",
                                   "Result stamped (w_end) to its put returned: check + encode")
            processed = tm.counter("lasp_detector_frames_processed_total", "Frames processed")
            dropped = tm.counter("lasp_detector_frames_dropped_total",
                                 "Frames replaced by newer ones before they could be taken")
            share = tm.gauge("lasp_detector_cpu_share", "Achieved CPU share while processing")
            node.subscribe("frames")
            out = node.publisher("detections", cfg.worker.name)
            log.info("%s ready: %s", cfg.worker.name, worker.describe())
            if getattr(node, "sim", None) is not None:  # shared/simclock/detector.py
                return run_sim_detector(node, worker, out, cfg.sim_latency, cfg.sim_factor)
            measuring = False
            publish_times: list[float] = []
            for ev in node.events():
                if ev.family != "frames":
                    continue
                if not measuring:  # the first frame: the replayer's clock is up
                    node.measure_clock_offset(
                        lambda c: setattr(worker, "clock_offset_us", c.offset_us))
                    measuring = True
                try:
                    got = worker.process(ev.message, ev.arrival_us)
                except ComputeProcessDied as exc:  # no plugin left to run frames on
                    log.error("%s: the detector stops", exc)
                    return 1
                dropped.inc(worker.frames.skipped_now)
                if got is None:
                    continue
                det, compute_s = got
                out.put(det)
                publish_s = (now_us() - det.w_end) / 1e6
                publish.observe(publish_s)
                publish_times.append(publish_s)
                processed.inc()
                latency.observe((det.w_end - det.w_recv) / 1e6)
                compute.observe(compute_s)
                if worker.meter.share:
                    share.set(worker.meter.share)
            node.finish(worker.counts())
            if publish_times:
                log.info("publish (stamp to put returned) p50 %.2f ms, max %.2f ms",
                         1e3 * sorted(publish_times)[len(publish_times) // 2],
                         1e3 * max(publish_times))
            log.info("done: %d frames processed, %d dropped, CPU share %.2f (%s)",
                     worker.frames.processed, worker.frames.dropped, worker.meter.share or 0.0,
                     worker.runner.throttle_description)
            # still inside the node, whose handler turns the launcher's end-of-run SIGTERM
            # into a flag: stopping the plugin's child takes seconds on a loaded host
            worker.close()
    finally:
        worker.close()
    return 0
