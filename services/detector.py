"""`lasp serve detector`: runs a detector plugin on the newest frame whenever it is free.

Frames arrive on a latest-wins inbox, so while a frame is being processed newer
ones replace each other and only the newest is taken next (the others are
dropped and counted). The worker may be limited to a CPU share (`--cpus`, the
kernel's CFS quota where possible) and/or padded to a latency drawn from a
platform profile (`--profile orin`). Achieved latencies are measured and sent
with every result.

Under a share s the plugin runs ceil(s) compute threads unless `--threads` says
otherwise (passed to plugins that take a `threads` option; torch's intra-op
threads are capped too), and the CFS period is `--cfs-period-us` (default
10 ms). The quota is per thread where the kernel allows it: the plugin is built
and run on one compute thread that enters the quota cgroup first (so torch's
pool, which that thread creates, is inside too), while receiving (Zenoh, the
inbox pump), the main loop and publishing stay outside — a spent quota slows the
detector, not the receiver. Where per-thread placement is refused, the whole
process is under the quota (the short period keeps its freezes short), else a
duty cycle. The mechanism, thread count and period are reported with every result.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time

from lasp.shared.throttle import DEFAULT_PERIOD_US, check_period, default_threads

from .common import add_common_arguments, service

log = logging.getLogger("lasp.services.detector")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p)
    env = os.environ.get
    p.add_argument("--name", default=env("LASP_WORKER", "detector-0"), help="worker name")
    p.add_argument("--detector", default=env("LASP_DETECTOR", "replay"), help="plugin name")
    p.add_argument(
        "--results",
        default=env("LASP_RESULTS"),
        help="results file for the replay plugin (env LASP_RESULTS)",
    )
    p.add_argument("--checkpoint", default=env("LASP_CHECKPOINT"), help="model checkpoint")
    p.add_argument(
        "--cpus",
        type=float,
        default=float(env("LASP_CPUS", "0") or 0),
        help="CPU share (e.g. 0.5); 0 = unlimited (env LASP_CPUS)",
    )
    p.add_argument(
        "--profile",
        default=env("LASP_PROFILE") or None,
        help="latency profile name or file, e.g. orin (env LASP_PROFILE)",
    )
    p.add_argument(
        "--threads",
        type=_positive_int,
        default=env("LASP_THREADS") or None,
        help="compute threads of the plugin; default ceil(--cpus) under a share, "
        "else the plugin's own (env LASP_THREADS)",
    )
    p.add_argument(
        "--cfs-period-us",
        type=_period,
        default=env("LASP_CFS_PERIOD_US") or DEFAULT_PERIOD_US,
        help=f"CFS period of the CPU quota, 1000..1000000 us (default {DEFAULT_PERIOD_US}; "
        "env LASP_CFS_PERIOD_US)",
    )
    p.add_argument(
        "--precision",
        default=env("LASP_PRECISION", "fp32") or "fp32",
        choices=("fp32", "bf16"),
        help="inference precision of plugins that take one (lasp); bf16 is the accelerated "
        "setting (env LASP_PRECISION)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the latency profile draws")


def _period(v: str | int) -> int:
    try:
        return check_period(v)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _positive_int(v: str | int) -> int:
    try:
        n = int(v)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"threads must be a whole number >= 1, got {v!r}")
    return n


def _plugin_options(args: argparse.Namespace) -> dict:
    """The plugin's keyword options; `threads` = --threads or ceil(--cpus) if it takes one."""
    from lasp.shared.detectors.base import detector_accepts

    if args.detector == "replay":
        if not args.results:
            raise ValueError("the replay detector needs --results FILE (or LASP_RESULTS)")
        opts: dict = {"results": args.results}
    else:
        opts = {"checkpoint": args.checkpoint} if args.checkpoint else {}
    if detector_accepts(args.detector, "threads"):
        threads = args.threads or default_threads(args.cpus or None)
        if threads:
            opts["threads"] = threads
    elif args.threads:
        raise ValueError(f"the {args.detector} detector takes no threads option (--threads)")
    precision = getattr(args, "precision", "fp32")
    if detector_accepts(args.detector, "precision"):
        opts["precision"] = precision
    elif precision != "fp32":
        raise ValueError(f"the {args.detector} detector runs in one precision only "
                         f"(--precision {precision})")
    return opts


def build_detector(args: argparse.Namespace):
    """The plugin (given its threads, see `_plugin_options`) and its compute thread count."""
    from lasp.shared.detectors.base import make_detector

    detector = make_detector(args.detector, **_plugin_options(args))
    return detector, _compute_threads(detector, args.threads or default_threads(args.cpus or None))


def _compute_threads(detector: object, wanted: int | None) -> int:
    """Cap torch's intra-op threads (if torch is loaded) and say how many compute threads run."""
    torch = sys.modules.get("torch")
    if torch is not None:
        if wanted:
            torch.set_num_threads(wanted)
        return int(torch.get_num_threads())
    return int(getattr(detector, "threads", None) or 1)


def start_plugin(args: argparse.Namespace):
    """(throttle, compute thread, plugin, its compute threads): the plugin built on the thread.

    The CPU quota (`limit_cpu(..., per_thread=True)`) comes first, then the
    :class:`ComputeThread` that enters it builds the plugin — torch imported and
    its pool created there, inside the quota — with the quota lifted meanwhile
    (start-up is not what is measured). Run the plugin's `detect` and `reset`
    through the thread's `call`. On an error everything is released and raised.
    """
    from lasp.shared.throttle import ComputeThread, limit_cpu

    throttle = limit_cpu(args.cpus or None, args.name, args.cfs_period_us, per_thread=True)
    worker = ComputeThread(throttle)
    try:
        with throttle.lifted():
            detector, threads = worker.call(build_detector, args)
    except BaseException:
        worker.close()
        throttle.release()
        raise
    return throttle, worker, detector, threads


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from lasp.shared.clock import ClockError, measure_offset, now_us
    from lasp.shared.detectors.base import CameraInput, FrameInput
    from lasp.shared.messages import Control, Detections
    from lasp.shared.metrics.results_io import ResultsFormatError
    from lasp.shared.profiles import ProfileError, load_profile
    from lasp.shared.throttle import ShareMeter
    from lasp.shared.transport import BusClosed

    try:
        profile = load_profile(args.profile) if args.profile else None
        throttle, worker, detector, threads = start_plugin(args)
    except (ValueError, ProfileError, ResultsFormatError, OSError) as exc:
        log.error("%s", exc)
        return 2
    description = str(getattr(detector, "description", detector.name))
    rng = np.random.default_rng(args.seed)
    meter = ShareMeter(throttle.cpu_time)  # the quota's threads (the whole process beside)
    try:
        with service(args, args.name) as rt:
            bus, tm = rt.bus, rt.telemetry
            latency = tm.histogram(
                "lasp_detector_latency_seconds", "Frame receipt to result sent (achieved)"
            )
            compute = tm.histogram("lasp_detector_compute_seconds", "Time inside the plugin")
            processed = tm.counter("lasp_detector_frames_processed_total", "Frames processed")
            dropped_c = tm.counter(
                "lasp_detector_frames_dropped_total",
                "Frames replaced by newer ones before they could be taken",
            )
            share_g = tm.gauge("lasp_detector_cpu_share", "Achieved CPU share while processing")
            frames = bus.subscribe(bus.topics.frames, stamped=True)  # latest wins
            out = bus.publisher(bus.topics.detections(args.name))
            ended = threading.Event()
            offset = {"us": 0}

            def on_control(c) -> None:
                if c.op == "shutdown" or (c.op == "end_of_stream" and c.sender == "replayer"):
                    ended.set()

            def measure() -> None:
                try:
                    offset["us"] = measure_offset(bus, args.run).offset_us
                    log.info("clock offset to the replayer: %d us", offset["us"])
                except ClockError as exc:
                    log.warning("no clock offset (%s); assuming 0", exc)

            bus.on(bus.topics.control, on_control)
            log.info(
                "%s ready: plugin %s, %d compute threads, throttle %s, profile %s",
                args.name,
                detector.name,
                threads,
                throttle.describe(),
                profile.name if profile else "none",
            )
            seq, scene, last_index, dropped = 0, None, -1, 0
            while not rt.stop.is_set():
                try:
                    got = frames.recv(0.2)
                except BusClosed:
                    break
                if got is None:
                    if ended.is_set():
                        break
                    continue
                arrival, frame = got
                if seq == 0:
                    threading.Thread(target=measure, daemon=True).start()
                if frame.scene != scene:
                    worker.call(detector.reset)
                    scene, last_index = frame.scene, -1
                skipped = max(0, frame.index - last_index - 1) if last_index >= 0 else frame.index
                dropped += skipped
                dropped_c.inc(skipped)
                last_index = frame.index
                w_start = now_us()
                with meter.measure():
                    try:
                        boxes, compute_s = worker.call(
                            _detect, detector, _frame_input(frame, CameraInput, FrameInput)
                        )
                    except Exception:
                        log.exception(
                            "detector failed on %s/%d; frame skipped", frame.scene, frame.index
                        )
                        continue
                    throttle.after_compute(compute_s)  # the duty-cycle fallback idles here
                if profile is not None:
                    target = w_start + int(profile.sample_ms(rng) * 1e3)
                    while now_us() < target:
                        time.sleep(max(0.0, (target - now_us()) / 1e6))
                w_end = now_us()
                share, process_share = meter.share, meter.process_share
                out.put(
                    Detections(
                        worker=args.name,
                        seq=seq,
                        detector=detector.name,
                        scene=frame.scene,
                        index=frame.index,
                        t0=frame.t,
                        w_frame=frame.wall,
                        w_recv=arrival,
                        w_start=w_start,
                        w_end=w_end,
                        boxes=boxes,
                        info={
                            "dropped": dropped,
                            "compute_ms": round(compute_s * 1e3, 3),
                            "cpu_share": round(share, 4) if share else 0.0,
                            # the quota's threads plus the harness's (receiving, encoding)
                            "process_cpu_share": round(process_share or 0.0, 4),
                            "threads": threads,
                            "throttle": throttle.describe(),
                            "clock_offset_us": offset["us"],
                            "profile": profile.name if profile else "",
                            "description": description,
                        },
                    )
                )
                seq += 1
                processed.inc()
                latency.observe((w_end - arrival) / 1e6)
                compute.observe(compute_s)
                if share:
                    share_g.set(share)
            bus.publish(
                bus.topics.control,
                Control(
                    op="end_of_stream",
                    sender=args.name,
                    wall=now_us(),
                    counts={"processed": seq, "dropped": dropped},
                ),
            )
            log.info(
                "done: %d frames processed, %d dropped, CPU share %.2f (%s)",
                seq,
                dropped,
                meter.share or 0.0,
                throttle.describe(),
            )
            time.sleep(0.2)
    finally:
        worker.close()
        throttle.release()
    return 0


def _detect(detector, frame) -> tuple[object, float]:
    """On the compute thread: the plugin's boxes and its time in seconds."""
    t0 = time.perf_counter()
    boxes = detector.detect(frame)
    return boxes, time.perf_counter() - t0


def _frame_input(frame, CameraInput, FrameInput):
    cams = tuple(
        CameraInput(c.channel, c.jpeg, c.intrinsic, c.sensor_to_ego, c.ego_to_global)
        for c in frame.cameras
    )
    return FrameInput(frame.scene, frame.index, frame.t, frame.sample_token, cams)
