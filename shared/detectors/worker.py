"""A detector worker's logic: a plugin run on the newest frame, throttled and padded.

No bus here: the detector service feeds :meth:`DetectionWorker.process` the frames
its node loop yields and publishes what it returns. The plugin is built and run
where the CPU quota is, while receiving and publishing stay outside: a spent
quota slows the detector, not the receiver. By default (`--isolation process`)
that is a child process, whole under the quota, with a GIL of its own
(shared/compute/process.py); `--isolation thread` runs it on a
:class:`ComputeThread` of this process under a per-thread quota, which shares the
GIL with the receiver. Under a share s the plugin runs ceil(s) compute threads
unless told otherwise. Frames the worker never took
(replaced by newer ones while it was busy) are counted from the index gaps.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..boxes import Boxes
from ..clock import now_us
from ..compute.cpu_budget import default_threads
from ..compute.cpu_meter import ShareMeter
from ..compute.process import ComputeProcess, ComputeProcessDied, compute_cpus, keep_off
from ..compute.thread import ComputeThread
from ..compute.throttle import limit_cpu
from ..messages import STARTED, Detections, Frame
from ..profiles import NO_PROFILE, LatencyProfile, load_profile
from ..settings import ISOLATIONS, SEED, SETTINGS, WORKER_NAME
from .base import CameraInput, FrameInput
from .registry import detector_accepts, make_detector

log = logging.getLogger("lasp.services.detector")


@dataclass(frozen=True)
class WorkerConfig:
    """What a detector worker runs and how (the detector service's options, typed)."""

    # every default is its option's in shared/settings.py (declared once there)
    name: str = WORKER_NAME.initial
    detector: str = SETTINGS["LASP_DETECTOR"].initial  # plugin name
    results: str | None = None  # the replay plugin's results file
    checkpoint: str | None = None
    cpus: float = SETTINGS["LASP_CPUS"].initial  # CPU share in cores, 0 = no limit
    threads: int | None = None  # compute threads; None: ceil(cpus) under a share
    cfs_period_us: int = SETTINGS["LASP_CFS_PERIOD_US"].initial
    precision: str = SETTINGS["LASP_PRECISION"].initial
    isolation: str = SETTINGS["LASP_ISOLATION"].initial  # where the plugin runs (ISOLATIONS)
    pin_compute: bool = SETTINGS["LASP_PIN_COMPUTE"].initial  # compute child on the last CPUs
    seed: int = SEED.initial  # of the latency profile's draws
    # the replayer's playback rate: profile latencies are data time
    rate: float = SETTINGS["LASP_RATE"].initial


def plugin_options(cfg: WorkerConfig) -> dict:
    """The plugin's keyword options; `threads` = --threads or ceil(--cpus) if it takes one."""
    if cfg.detector == "replay":
        if not cfg.results:
            raise ValueError("the replay detector needs --results FILE (or LASP_RESULTS)")
        opts: dict = {"results": cfg.results}
    else:
        opts = {"checkpoint": cfg.checkpoint} if cfg.checkpoint else {}
    if detector_accepts(cfg.detector, "threads"):
        threads = cfg.threads or default_threads(cfg.cpus or None)
        if threads:
            opts["threads"] = threads
    elif cfg.threads:
        raise ValueError(f"the {cfg.detector} detector takes no threads option (--threads)")
    if detector_accepts(cfg.detector, "precision"):
        opts["precision"] = cfg.precision
    elif cfg.precision != "fp32":
        raise ValueError(f"the {cfg.detector} detector runs in one precision only "
                         f"(--precision {cfg.precision})")
    return opts


def build_detector(cfg: WorkerConfig) -> tuple[object, int]:
    """The plugin (given its threads, see `plugin_options`) and its compute thread count."""
    detector = make_detector(cfg.detector, **plugin_options(cfg))
    return detector, _compute_threads(detector, cfg.threads or default_threads(cfg.cpus or None))


def _compute_threads(detector: object, wanted: int | None) -> int:
    """Cap torch's intra-op threads (if torch is loaded) and say how many compute threads run."""
    torch = sys.modules.get("torch")
    if torch is not None:
        if wanted:
            torch.set_num_threads(wanted)
        return int(torch.get_num_threads())
    return int(getattr(detector, "threads", None) or 1)


class ThreadRunner:
    """The plugin on a :class:`ComputeThread` of this process under a per-thread quota.

    The receiving threads stay outside the cgroup, but not outside the GIL (see
    shared/compute/process.py): kept for hosts that cannot spawn a child.
    """

    def __init__(self, cfg: WorkerConfig) -> None:
        self.throttle = limit_cpu(cfg.cpus or None, cfg.name, cfg.cfs_period_us,
                                  per_thread=True)
        self.thread = ComputeThread(self.throttle)
        try:
            with self.throttle.lifted():
                self.detector, self.threads = self.thread.call(build_detector, cfg)
        except BaseException:
            self.close()
            raise
        self.name, self.description = plugin_identity(self.detector)
        self.throttle_description = self.throttle.describe()

    def reset(self) -> None:
        self.thread.call(self.detector.reset)

    def detect(self, frame: FrameInput) -> tuple[Boxes, float]:
        boxes, compute_s = self.thread.call(detect_timed, self.detector, frame)
        self.throttle.after_compute(compute_s)  # the duty-cycle fallback idles here
        return boxes, compute_s

    def cpu_time(self) -> float:
        return self.throttle.cpu_time()

    def process_cpu_time(self) -> float:
        return time.process_time()

    def close(self) -> None:
        self.thread.close()
        self.throttle.release()


def plugin_identity(detector: object) -> tuple[str, str]:
    """The plugin's name and its description for the report (the name if it has none)."""
    return detector.name, str(getattr(detector, "description", detector.name))


def _describe_plugin(state: tuple[object, int]) -> tuple[str, str, int]:
    """In the compute child: what the parent reports (name, description, threads)."""
    detector, threads = state
    return (*plugin_identity(detector), threads)


def _reset_plugin(state: tuple[object, int]) -> None:
    state[0].reset()


def _detect_in_child(state: tuple[object, int], frame: FrameInput) -> tuple[Boxes, float]:
    return detect_timed(state[0], frame)


class ProcessRunner:
    """The plugin in a child process under a whole-process quota (the default isolation).

    The detector process keeps its GIL to itself: receiving and publishing never
    wait for a throttled plugin (shared/compute/process.py).
    """

    def __init__(self, cfg: WorkerConfig) -> None:
        share = cfg.cpus or None
        cpus = compute_cpus(share) if cfg.pin_compute else None
        self.child = ComputeProcess(build_detector, (cfg,), share=share,
                                    name=cfg.name, period_us=cfg.cfs_period_us,
                                    describe=_describe_plugin, cpus=cpus)
        # this process (the bus session it opens next: receiving, publishing) stays off
        # the child's CPUs, so the child's refilled quota never lands on the receiver
        keep_off(cpus)
        self.name, self.description, self.threads = self.child.info.info
        where = ",".join(map(str, self.child.info.cpus))
        self.throttle_description = f"{self.child.info.throttle} (child process, CPUs {where})"

    def reset(self) -> None:
        self.child.call(_reset_plugin)

    def detect(self, frame: FrameInput) -> tuple[Boxes, float]:
        return self.child.call(_detect_in_child, frame)

    def cpu_time(self) -> float:
        return self.child.cpu_time()

    def process_cpu_time(self) -> float:
        """The child's and this process's (receiving, encoding) CPU seconds."""
        return self.child.cpu_time() + time.process_time()

    def close(self) -> None:
        self.child.close()


def start_plugin(cfg: WorkerConfig) -> ThreadRunner | ProcessRunner:
    """The plugin built where it will run, with the quota lifted meanwhile (start-up is not
    what is measured); on an error everything is released and raised."""
    isolation = cfg.isolation or "process"
    if isolation not in ISOLATIONS:
        raise ValueError(f"isolation must be one of {ISOLATIONS}, not {isolation!r}")
    return ProcessRunner(cfg) if isolation == "process" else ThreadRunner(cfg)


def detect_timed(detector, frame: FrameInput) -> tuple[Boxes, float]:
    """On the compute thread: the plugin's boxes and its time in seconds."""
    t0 = time.perf_counter()
    boxes = detector.detect(frame)
    return boxes, time.perf_counter() - t0


def frame_input(frame: Frame) -> FrameInput:
    """The plugin's view of a bus frame."""
    cams = tuple(CameraInput(c.channel, c.jpeg, c.intrinsic, c.sensor_to_ego, c.ego_to_global)
                 for c in frame.cameras)
    return FrameInput(frame.scene, frame.index, frame.t, frame.sample_token, cams)


def profile_of(name: str | None) -> LatencyProfile | None:
    return None if (name or "").lower() in NO_PROFILE else load_profile(str(name))


@dataclass
class FrameAccount:
    """Which frames of the playing scene were taken and which were never seen."""

    scene: str | None = None
    last_index: int = -1
    dropped: int = 0
    processed: int = 0
    failed: int = 0
    skipped_now: int = field(default=0, repr=False)
    # this process' start: a worker the engine restarted numbers its results from 0 again
    started_us: int = field(default_factory=now_us)

    def take(self, scene: str, index: int) -> bool:
        """Account for a frame; True if it starts a new scene (the plugin must reset)."""
        new_scene = scene != self.scene
        if new_scene:
            self.scene, self.last_index = scene, -1
        self.skipped_now = max(0, index - self.last_index - 1) if self.last_index >= 0 else index
        self.dropped += self.skipped_now
        self.last_index = index
        return new_scene


class DetectionWorker:
    """The plugin on its compute thread, under its throttle, padded to its profile."""

    def __init__(self, cfg: WorkerConfig, profile: LatencyProfile | None) -> None:
        self.name = cfg.name
        self.rate = float(cfg.rate or 1.0)
        # the profile is in data time; played at `rate`, a data-time latency L takes L / rate
        # of wall time (time dilation), so the padding is drawn from the profile scaled so
        self.profile = profile.scaled(1.0 / self.rate) if profile and self.rate != 1.0 else profile
        self.runner = start_plugin(cfg)
        self.threads = self.runner.threads
        self.description = self.runner.description
        self.seed = cfg.seed
        self.rng = np.random.default_rng(cfg.seed)
        self.meter = ShareMeter(self.runner.cpu_time, self.runner.process_cpu_time)
        self.frames = FrameAccount()
        self.clock_offset_us = 0

    def describe(self) -> str:
        return (f"plugin {self.runner.name}, {self.threads} compute threads, throttle "
                f"{self.runner.throttle_description}, profile "
                f"{self.profile.name if self.profile else 'none'}"
                + (f" (time dilation: rate {self.rate:g}, padded to latency / rate in wall "
                   "time)" if self.rate != 1.0 else ""))

    def process(self, frame: Frame, arrival_us: int, *,
                latency: Callable[[float], int] | None = None,
                extra_info: dict | None = None) -> tuple[Detections, float] | None:
        """The result for `frame` and the plugin's compute seconds, or None if it failed.

        `latency` (the simulated clock, shared/simclock/detector.py): the result's latency in
        µs given the compute seconds, stamped as w_end = w_start + latency on the virtual
        clock instead of padded to in wall time; `extra_info` joins the result's info."""
        if self.frames.take(frame.scene, frame.index):
            self.runner.reset()
        w_start = now_us()
        with self.meter.measure():
            try:
                boxes, compute_s = self.runner.detect(frame_input(frame))
            except ComputeProcessDied:
                raise  # no plugin left: the service ends, and the run says so
            except Exception:
                self.frames.failed += 1
                log.exception("detector failed on %s/%d; frame skipped", frame.scene, frame.index)
                return None
        if self.profile is not None and latency is None:
            target = w_start + int(self.profile.sample_ms(self.rng) * 1e3)
            while now_us() < target:
                time.sleep(max(0.0, (target - now_us()) / 1e6))
        share, process_share = self.meter.share, self.meter.process_share
        det = Detections(
            worker=self.name, seq=self.frames.processed, detector=self.runner.name,
            scene=frame.scene, index=frame.index, t0=frame.t, w_frame=frame.wall,
            w_recv=arrival_us, w_start=w_start,
            w_end=now_us() if latency is None else w_start + latency(compute_s), boxes=boxes,
            info={
                "dropped": self.frames.dropped,
                "compute_ms": round(compute_s * 1e3, 3),
                "cpu_share": round(share, 4) if share else 0.0,
                # the quota's threads plus the harness's (receiving, encoding)
                "process_cpu_share": round(process_share or 0.0, 4),
                "threads": self.threads,
                "throttle": self.runner.throttle_description,
                "clock_offset_us": self.clock_offset_us,
                "profile": self.profile.name if self.profile else "",
                "rate": self.rate,  # the playback rate the profile was dilated by
                "description": self.description,
                STARTED: self.frames.started_us,
                **(extra_info or {}),
            },
        )
        self.frames.processed += 1
        return det, compute_s

    def counts(self) -> dict[str, int]:
        """What the end of stream reports."""
        return {"processed": self.frames.processed, "dropped": self.frames.dropped,
                STARTED: self.frames.started_us}

    def close(self) -> None:
        """Stop the plugin; idempotent (the detector closes it inside its node, and again on
        the way out should the node never have opened)."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        self.runner.close()
