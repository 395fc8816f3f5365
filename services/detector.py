"""`lasp serve detector`: runs a detector plugin on the newest frame whenever it is free.

Frames arrive latest-wins, so while a frame is being processed newer ones replace
each other and only the newest is taken next (the others are counted as dropped).
The worker may be limited to a CPU share (`--cpus`, the kernel's CFS quota, per
compute process by default, with a `--cfs-period-us` period) and/or
padded to a latency drawn from a platform profile (`--profile orin`); the logic is
in shared/detectors/worker.py. Achieved latencies are sent with every result.
"""

from __future__ import annotations

import argparse
import logging

from lasp.arguments import add_node_arguments, add_setting, node_config
from lasp.shared.clock import now_us
from lasp.shared.compute.process import ComputeProcessDied
from lasp.shared.detectors.worker import ISOLATIONS, DetectionWorker, WorkerConfig, profile_of
from lasp.shared.metrics.results_io import ResultsFormatError
from lasp.shared.node import Node, node_spec
from lasp.shared.profiles import ProfileError
from lasp.shared.settings import WORKER, default

log = logging.getLogger("lasp.services.detector")

SPEC = node_spec("detector", subscribes=("frames", "clock"), publishes=("detections",))


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_node_arguments(p)
    p.add_argument("--name", default=default("LASP_WORKER") or WORKER, help="worker name")
    p.add_argument("--detector", default=default("LASP_DETECTOR"),
                   help="plugin name: lasp or replay (env LASP_DETECTOR)")
    p.add_argument("--results", default=default("LASP_RESULTS"),
                   help="results file for the replay plugin (env LASP_RESULTS)")
    p.add_argument("--checkpoint", default=default("LASP_CHECKPOINT"), help="model checkpoint")
    add_setting(p, "LASP_CPUS")
    add_setting(p, "LASP_PROFILE")
    add_setting(p, "LASP_THREADS")
    add_setting(p, "LASP_CFS_PERIOD_US")
    p.add_argument("--precision", default=default("LASP_PRECISION"), choices=("fp32", "bf16"),
                   help="inference precision of plugins that take one (lasp); bf16 is the "
                   "accelerated setting (env LASP_PRECISION)")
    p.add_argument("--isolation", default=default("LASP_ISOLATION"), choices=ISOLATIONS,
                   help="where the plugin runs under the quota: process (a child with its own "
                   "GIL: the receiver never waits for it) or thread (env LASP_ISOLATION)")
    p.add_argument("--pin-compute", action=argparse.BooleanOptionalAction,
                   default=default("LASP_PIN_COMPUTE") != "0",
                   help="keep the compute child on the last ceil(--cpus) CPUs, leaving the "
                   "first to receiving (default on; env LASP_PIN_COMPUTE=0 turns it off)")
    p.add_argument("--seed", type=int, default=0, help="seed of the latency profile draws")
    add_setting(p, "LASP_RATE")


def worker_config(args: argparse.Namespace) -> WorkerConfig:
    """The worker's options of :func:`add_arguments`, typed."""
    return WorkerConfig(
        name=args.name, detector=args.detector, results=args.results,
        checkpoint=args.checkpoint, cpus=args.cpus, threads=args.threads,
        cfs_period_us=args.cfs_period_us, precision=args.precision, isolation=args.isolation,
        pin_compute=args.pin_compute, seed=args.seed, rate=args.rate)


def run(args: argparse.Namespace) -> int:
    try:
        worker = DetectionWorker(worker_config(args), profile_of(args.profile))
    except (ValueError, ProfileError, ResultsFormatError, OSError, ComputeProcessDied,
            TimeoutError) as exc:
        log.error("%s", exc)
        return 2
    try:
        with Node(node_config(args), args.name, SPEC) as node:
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
            out = node.publisher("detections", args.name)
            log.info("%s ready: %s", args.name, worker.describe())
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
    finally:
        worker.close()
    return 0
