"""`lasp serve replayer`: plays a dataroot's camera sweeps by their data timestamps.

Each frame (six JPEGs, calibration, poses) and its tick are built and encoded
before they are due, with `wall` set to the scheduled time w(t); the replayer
then sleeps until w(t) (sleep, then spin the last millisecond) and only puts
them. Scenes play one after another; each gets its own epoch on the clock
queryable. After the last frame it sends `end_of_stream` with its counts.
"""

from __future__ import annotations

import argparse
import logging
import os
import time

import numpy as np

from .common import add_common_arguments, service

log = logging.getLogger("lasp.services.replayer")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p)
    p.add_argument("--data", default=os.environ.get("LASP_DATA"), help="dataroot (env LASP_DATA)")
    p.add_argument("--version", default=None, help="table folder, e.g. v1.0-mini")
    p.add_argument(
        "--split",
        default=os.environ.get("LASP_SPLIT") or None,
        help="scenes of this split in splits.json (env LASP_SPLIT)",
    )
    p.add_argument("--scenes", default=None, help="comma-separated scene names")
    p.add_argument(
        "--rate",
        type=float,
        default=float(os.environ.get("LASP_RATE", "1.0")),
        help="playback speed: 2 plays twice as fast as real time (env LASP_RATE)",
    )
    p.add_argument("--start-offset", type=float, default=0.0, help="seconds skipped per scene")
    p.add_argument("--max-frames", type=int, default=0, help="frames per scene, 0 = all")
    p.add_argument("--loop", type=int, default=1, help="play the scene list this many times")
    p.add_argument(
        "--wait-for",
        default=os.environ.get("LASP_WAIT_FOR", ""),
        help="comma-separated services whose liveliness to await before playing",
    )
    p.add_argument("--wait-timeout", type=float, default=120.0)
    p.add_argument(
        "--nice",
        type=int,
        default=int(os.environ.get("LASP_REPLAYER_NICE", "-10")),
        help="scheduling niceness of the replayer (a sensor's driver runs ahead of the "
        "detector: a negative value needs root or CAP_SYS_NICE; refused values are kept "
        "as they are and logged; env LASP_REPLAYER_NICE)",
    )
    p.add_argument(
        "--lead",
        type=float,
        default=1.0,
        help="seconds between everyone being up and the first frame",
    )
    p.add_argument("--scene-gap", type=float, default=0.5, help="seconds between scenes")


def run(args: argparse.Namespace) -> int:
    from lasp.shared.clock import ClockServer, Epoch, now_us, sleep_until
    from lasp.shared.data.errors import DatasetError
    from lasp.shared.data.reader import Dataset
    from lasp.shared.messages import Control

    if not args.data:
        log.error("no dataroot: pass --data or set LASP_DATA")
        return 2
    try:
        scenes = args.scenes.split(",") if args.scenes else None
        ds = Dataset(args.data, args.version, split=None if scenes else args.split, scenes=scenes)
    except DatasetError as exc:
        log.error("%s", exc)
        return 2
    if not ds.scenes:
        log.error("no scenes to play in %s", args.data)
        return 2
    log.info("niceness %d", raise_priority(args.nice))  # before the session: threads inherit
    with service(args, "replayer") as rt:
        bus, tm = rt.bus, rt.telemetry
        jitter = tm.histogram(
            "lasp_replayer_publish_jitter_seconds",
            "How late each frame was put after its scheduled wall time",
        )
        frames_total = tm.counter("lasp_replayer_frames_total", "Frames published")
        prepare = tm.histogram(
            "lasp_replayer_prepare_seconds", "Time to read and encode a frame before it is due"
        )
        data_time = tm.gauge("lasp_replayer_data_time_seconds", "Data time being played")
        clock = ClockServer(bus)
        frame_pub = bus.publisher(bus.topics.frames)
        tick_pub = bus.publisher(bus.topics.ticks)
        control_pub = bus.publisher(bus.topics.control)
        if not _wait_for(rt, args.wait_for, args.wait_timeout):
            return 3
        lateness: list[int] = []
        put_wall: list[int] = []
        data_t: list[int] = []
        scene_of: list[int] = []
        published = 0
        w_next = now_us() + int(args.lead * 1e6)
        try:
            for _ in range(max(1, args.loop)):
                for n_scene, scene in enumerate(ds.scenes):
                    frames = _scene_frames(scene, args.start_offset, args.max_frames)
                    if not frames:
                        continue
                    epoch = Epoch(w_next, frames[0].timestamp, args.rate)
                    clock.set_epoch(epoch)
                    log.info(
                        "playing %s: %d frames from t=%d at rate %.2f",
                        scene.name,
                        len(frames),
                        frames[0].timestamp,
                        args.rate,
                    )
                    for k, frame in enumerate(frames):
                        if rt.stop.is_set():
                            raise KeyboardInterrupt
                        t_build = time.perf_counter()
                        due = epoch.wall(frame.timestamp)
                        payload, tick = _encode(
                            args.run, scene, frame, due, last=k == len(frames) - 1
                        )
                        prepare.observe(time.perf_counter() - t_build)
                        late = sleep_until(due)
                        frame_pub.put_bytes(payload)
                        tick_pub.put_bytes(tick)
                        lateness.append(late)
                        put_wall.append(due + late)
                        data_t.append(frame.timestamp)
                        scene_of.append(n_scene)
                        jitter.observe(late / 1e6)
                        frames_total.inc()
                        data_time.set(frame.timestamp / 1e6)
                        published += 1
                    w_next = epoch.wall(frames[-1].timestamp) + int(args.scene_gap * 1e6)
        except KeyboardInterrupt:
            log.info("stopped after %d frames", published)
        except DatasetError as exc:
            log.error("%s", exc)
            return 2
        counts = {"frames": published, "ticks": published, "scenes": len(ds.scenes),
                  **publish_stats(lateness, put_wall, data_t, args.rate, scene_of)}
        control_pub.put(
            Control(op="end_of_stream", sender="replayer", wall=now_us(), counts=counts)
        )
        log.info("end of stream: %s", counts)
        time.sleep(0.2)  # let reliable messages leave before the session closes
        clock.close()
    return 0


def raise_priority(nice: int) -> int:
    """Set this thread's niceness (threads created later inherit it); returns what holds."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError as exc:
        log.info("niceness %d refused (%s); kept %d", nice, exc.strerror,
                 os.getpriority(os.PRIO_PROCESS, 0))
    return os.getpriority(os.PRIO_PROCESS, 0)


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


def _wait_for(rt, names: str, timeout: float) -> bool:
    wanted = [n.strip() for n in names.split(",") if n.strip()]
    if not wanted:
        return True
    watcher = rt.bus.watch_alive()
    deadline = time.monotonic() + timeout
    try:
        for name in wanted:
            while not watcher.wait(name, True, timeout=0.5):
                if rt.stop.is_set():
                    return False
                if time.monotonic() > deadline:
                    missing = sorted(set(wanted) - set(watcher.alive))
                    log.error("services not up after %.0f s: %s", timeout, ", ".join(missing))
                    return False
        log.info("all up: %s", ", ".join(wanted))
        return True
    finally:
        watcher.close()


def _scene_frames(scene, start_offset: float, max_frames: int) -> list:
    frames = scene.frames
    if start_offset > 0 and frames:
        t_start = frames[0].timestamp + int(start_offset * 1e6)
        frames = [f for f in frames if f.timestamp >= t_start]
    return frames[:max_frames] if max_frames > 0 else frames


def _encode(run: str, scene, frame, due: int, last: bool) -> tuple[bytes, bytes]:
    """The frame and tick payloads of one sweep, stamped with its scheduled wall time."""
    from lasp.shared.messages import Camera, Frame, Tick, encode

    cams = [
        Camera(
            c.channel, c.timestamp, c.jpeg_bytes(), c.intrinsic, c.sensor_to_ego, c.ego_to_global
        )
        for c in frame.cameras
    ]
    # Results of sweeps that are not key frames are filed under the CAM_FRONT sample_data token.
    key = frame.sample_token if frame.is_key_frame else frame.cameras[0].sample_data_token
    msg = Frame.from_cameras(
        cams,
        run=run,
        scene=scene.token,
        index=frame.index,
        t=frame.timestamp,
        wall=due,
        last=last,
        sample_token=key,
    )
    tick = Tick(scene=scene.token, index=frame.index, t=frame.timestamp, wall=due, last=last)
    return encode(msg), encode(tick)
