"""The replayer's logic: which sweeps play, their encoded payloads, and how on time they went.

No bus here: the replayer service builds each sweep's frame and tick payloads
before they are due (:func:`encode_sweep`), sleeps until their wall time, puts
them, and records the put in a :class:`PlaybackLog`, whose counts go into its
end of stream (jitter, achieved against asked frame period).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

import numpy as np

from ..messages import Camera, Frame, MessageError, Tick, encode
from .errors import DatasetError
from .frames import Frame as Sweep
from .reader import SceneInfo as Scene

log = logging.getLogger("lasp.services.replayer")


def raise_priority(nice: int) -> int:
    """Set this thread's niceness (threads created later inherit it); returns what holds."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError as exc:
        log.info("niceness %d refused (%s); kept %d", nice, exc.strerror,
                 os.getpriority(os.PRIO_PROCESS, 0))
    return os.getpriority(os.PRIO_PROCESS, 0)


def realtime_scheduling(priority: int) -> int:
    """SCHED_FIFO at `priority` for the calling thread; returns the priority held (0: none).

    A sensor's driver is woken by its timer whatever else the host runs; with eight
    processes on two cores a niceness alone still leaves the replayer's wake-up
    behind a running task's slice (p99 ~3.4 ms measured). A real-time thread
    preempts them at once. Only the calling (timer) thread is changed, after the
    bus session has made its own threads; it sleeps between frames and spins at
    most 1 ms per frame, so it cannot starve the host. Refused (no root or
    CAP_SYS_NICE) -> 0, logged, and the niceness stays the fallback.
    """
    if priority <= 0:
        return 0
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        log.info("real-time priority %d refused (%s); normal scheduling kept", priority,
                 getattr(exc, "strerror", None) or exc)
        return 0
    return priority


def scene_sweeps(scene: Scene, start_offset_s: float, max_frames: int) -> list[Sweep]:
    """The sweeps of `scene` to play: from `start_offset_s` on, at most `max_frames` (0 = all)."""
    frames = scene.frames
    if start_offset_s > 0 and frames:
        t_start = frames[0].timestamp + int(start_offset_s * 1e6)
        frames = [f for f in frames if f.timestamp >= t_start]
    return frames[:max_frames] if max_frames > 0 else frames


def result_key(frame: Sweep) -> str:
    """The token a sweep's results are filed under: its sample's for a key frame, else its
    CAM_FRONT sample_data token (what the replayer sends as the frame's sample_token)."""
    return frame.sample_token if frame.is_key_frame else frame.cameras[0].sample_data_token


def encode_sweep(run: str, scene: Scene, frame: Sweep, due: int, last: bool
                 ) -> tuple[bytes, bytes]:
    """The frame and tick payloads of one sweep, stamped with its scheduled wall time.

    A camera image the frame message refuses (empty, not a JPEG) is a DatasetError
    naming the file and the frame's data time, not a bare message error."""
    cams = [Camera(c.channel, c.timestamp, c.jpeg_bytes(), c.intrinsic, c.sensor_to_ego,
                   c.ego_to_global) for c in frame.cameras]
    kw = {"run": run, "scene": scene.token, "index": frame.index, "t": frame.timestamp,
          "wall": due, "last": last, "sample_token": result_key(frame)}
    try:
        msg = Frame.from_cameras(cams, **kw)
    except MessageError as exc:
        raise DatasetError(_bad_image(scene, frame, cams, kw, exc)) from None
    tick = Tick(scene=scene.token, index=frame.index, t=frame.timestamp, wall=due, last=last)
    return encode(msg), encode(tick)


def _bad_image(scene: Scene, frame: Sweep, cams: list[Camera], kw: dict,
               exc: MessageError) -> str:
    """Which camera's image the frame refused: each is tried alone, by the message's own
    check (if every one fails alone, the fault is not an image's)."""
    where = f"frame {frame.index} of {scene.name} at t={frame.timestamp} us"
    bad = []
    for view, cam in zip(frame.cameras, cams, strict=True):
        try:
            Frame.from_cameras([cam], **kw)
        except MessageError as one:
            bad.append(f"{view.path}: bad image ({len(cam.jpeg)} bytes: {one}), {where}")
    return bad[0] if 0 < len(bad) < len(cams) else f"{where}: {exc}"


def publish_stats(lateness_us: list[int], put_wall_us: list[int], data_t_us: list[int],
                  rate: float, scene: list[int] | None = None) -> dict[str, int]:
    """Jitter (how late each put was) and the achieved frame period against the asked one.

    Periods are taken between frames of one scene (`scene`: an index per frame), so
    scene gaps do not count; the period asked for is the data period / rate.
    """
    lat = np.asarray(lateness_us or [0], np.int64)
    out: dict[str, int] = {
        "jitter_p50_us": int(np.percentile(lat, 50)),
        "jitter_p99_us": int(np.percentile(lat, 99)),
        "jitter_max_us": int(lat.max()),
    }
    dw = np.diff(np.asarray(put_wall_us, np.int64))
    dt = np.diff(np.asarray(data_t_us, np.int64))
    sc = np.diff(np.asarray(scene if scene is not None else [0] * len(data_t_us)))
    same_scene = (sc == 0) & (dt > 0) & (dw > 0)
    if same_scene.any():
        asked = dt[same_scene] / rate
        got = dw[same_scene]
        out |= {  # whole non-negative numbers: what a control message's counts carry
            "period_p50_us": int(np.median(got)),
            "period_asked_p50_us": int(np.median(asked)),
            "period_ratio_ppm": round(1e6 * float(np.median(got / asked))),
            "period_error_p99_us": int(np.percentile(np.abs(got - asked), 99)),
        }
    return out


@dataclass
class PlaybackLog:
    """Every put of the run: how late, when, which data time, which scene."""

    rate: float
    lateness: list[int] = field(default_factory=list)
    put_wall: list[int] = field(default_factory=list)
    data_t: list[int] = field(default_factory=list)
    scene_of: list[int] = field(default_factory=list)

    def record(self, due: int, late: int, t: int, scene_index: int) -> None:
        self.lateness.append(late)
        self.put_wall.append(due + late)
        self.data_t.append(t)
        self.scene_of.append(scene_index)

    @property
    def published(self) -> int:
        return len(self.lateness)

    def counts(self, scenes: int, realtime_priority: int = 0) -> dict[str, int]:
        """The end of stream's counts (with the timer thread's real-time priority, 0: none)."""
        return {"frames": self.published, "ticks": self.published, "scenes": scenes,
                "realtime_priority": realtime_priority,
                **publish_stats(self.lateness, self.put_wall, self.data_t, self.rate,
                                self.scene_of)}
