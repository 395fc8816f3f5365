"""`lasp serve replayer`: plays a dataroot's camera sweeps by their data timestamps.

Each frame (six JPEGs, calibration, poses) and its tick are built and encoded
before they are due, with `wall` set to the scheduled time w(t); the replayer
then sleeps until w(t) (sleep, then spin the last millisecond) and only puts
them. Scenes play one after another; each gets its own epoch on the clock
queryable. After the last frame it sends `end_of_stream` with its counts
(shared/data/playback.py holds the logic).
"""

from __future__ import annotations

import argparse
import logging
import time

from lasp.arguments import add_node_arguments, add_setting, node_config
from lasp.shared.clock import ClockServer, Epoch, now_us, sleep_until
from lasp.shared.contract import REPLAYER
from lasp.shared.data.errors import DatasetError
from lasp.shared.data.playback import (
    PlaybackLog,
    encode_sweep,
    raise_priority,
    realtime_scheduling,
    scene_sweeps,
)
from lasp.shared.data.reader import Dataset
from lasp.shared.node import Node, node_spec, wait_for_services
from lasp.shared.settings import default

log = logging.getLogger("lasp.services.replayer")

SPEC = node_spec("replayer", publishes=("frames", "ticks", "clock"))


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_node_arguments(p)
    p.add_argument("--data", default=default("LASP_DATA"), help="dataroot (env LASP_DATA)")
    p.add_argument("--version", default=None, help="table folder, e.g. v1.0-mini")
    p.add_argument("--split", default=default("LASP_SPLIT"),
                   help="scenes of this split in splits.json (env LASP_SPLIT)")
    p.add_argument("--scenes", default=None, help="comma-separated scene names")
    add_setting(p, "LASP_RATE")
    p.add_argument("--start-offset", type=float, default=0.0, help="seconds skipped per scene")
    p.add_argument("--max-frames", type=int, default=0, help="frames per scene, 0 = all")
    p.add_argument("--loop", type=int, default=1, help="play the scene list this many times")
    p.add_argument("--wait-for", default=default("LASP_WAIT_FOR") or "",
                   help="comma-separated services whose liveliness to await before playing")
    p.add_argument("--wait-timeout", type=float, default=120.0)
    p.add_argument("--nice", type=int, default=int(default("LASP_REPLAYER_NICE")),
                   help="scheduling niceness of the replayer (a sensor's driver runs ahead of "
                   "the detector: a negative value needs root or CAP_SYS_NICE; refused values "
                   "are kept as they are and logged; env LASP_REPLAYER_NICE)")
    p.add_argument("--realtime-priority", type=int,
                   default=int(default("LASP_REPLAYER_RT_PRIORITY")),
                   help="SCHED_FIFO priority of the replayer's timer thread, 1..99, 0 = off "
                   "(needs root or CAP_SYS_NICE; refused = normal scheduling, logged and "
                   "reported; env LASP_REPLAYER_RT_PRIORITY)")
    p.add_argument("--lead", type=float, default=1.0,
                   help="seconds between everyone being up and the first frame")
    p.add_argument("--scene-gap", type=float, default=0.5, help="seconds between scenes")


def run(args: argparse.Namespace) -> int:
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
    with Node(node_config(args), REPLAYER, SPEC) as node:
        tm = node.telemetry
        jitter = tm.histogram("lasp_replayer_publish_jitter_seconds",
                              "How late each frame was put after its scheduled wall time")
        frames_total = tm.counter("lasp_replayer_frames_total", "Frames published")
        prepare = tm.histogram("lasp_replayer_prepare_seconds",
                               "Time to read and encode a frame before it is due")
        data_time = tm.gauge("lasp_replayer_data_time_seconds", "Data time being played")
        node.spec.check_publish("clock")
        clock = ClockServer(node.bus)
        frame_pub, tick_pub = node.publisher("frames"), node.publisher("ticks")
        wanted = [n.strip() for n in args.wait_for.split(",") if n.strip()]
        if not wait_for_services(node, wanted, args.wait_timeout):
            return 3
        realtime = realtime_scheduling(args.realtime_priority)  # the timer thread only
        played = PlaybackLog(args.rate)
        w_next = now_us() + int(args.lead * 1e6)
        try:
            for _ in range(max(1, args.loop)):
                for n_scene, scene in enumerate(ds.scenes):
                    frames = scene_sweeps(scene, args.start_offset, args.max_frames)
                    if not frames:
                        continue
                    epoch = Epoch(w_next, frames[0].timestamp, args.rate)
                    clock.set_epoch(epoch)
                    log.info("playing %s: %d frames from t=%d at rate %.2f", scene.name,
                             len(frames), frames[0].timestamp, args.rate)
                    for k, frame in enumerate(frames):
                        if node.stop.is_set():
                            raise KeyboardInterrupt
                        t_build = time.perf_counter()
                        due = epoch.wall(frame.timestamp)
                        payload, tick = encode_sweep(args.run, scene, frame, due,
                                                     last=k == len(frames) - 1)
                        prepare.observe(time.perf_counter() - t_build)
                        late = sleep_until(due)
                        frame_pub.put_bytes(payload)
                        tick_pub.put_bytes(tick)
                        played.record(due, late, frame.timestamp, n_scene)
                        jitter.observe(late / 1e6)
                        frames_total.inc()
                        data_time.set(frame.timestamp / 1e6)
                    w_next = epoch.wall(frames[-1].timestamp) + int(args.scene_gap * 1e6)
        except KeyboardInterrupt:
            log.info("stopped after %d frames", played.published)
        except DatasetError as exc:
            log.error("%s", exc)
            return 2
        counts = played.counts(len(ds.scenes), realtime)
        node.finish(counts)
        log.info("end of stream: %s", counts)
        clock.close()
    return 0
