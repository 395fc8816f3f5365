"""`lasp serve replayer`: plays a dataroot's camera sweeps by their data timestamps.

Each frame (six JPEGs, calibration, poses) and its tick are built and encoded
before they are due, with `wall` set to the scheduled time w(t); the replayer
then sleeps until w(t) (sleep, then spin the last millisecond) and only puts
them. Scenes play one after another; each gets its own epoch on the clock
queryable. After the last frame it sends `end_of_stream` with its counts
(shared/data/playback.py holds the logic).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

from lasp.shared import settings as opt  # every option's one declaration
from lasp.shared.clock import Epoch, now_us, sleep_until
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
from lasp.shared.node import Node, NodeConfig, NodeFactory, node_spec, wait_for_services
from lasp.shared.simclock.conductor import conductor

log = logging.getLogger("lasp.services.replayer")

SPEC = node_spec("replayer", publishes=("frames", "ticks", "clock"))


@dataclass(frozen=True)
class Config:
    """What the replayer plays and how: its command line (shared/settings.py), typed."""

    data: str | None = None  # the dataroot
    version: str | None = None  # its table folder, e.g. v1.0-mini
    split: str | None = None  # scenes of this split in splits.json (None: all)
    scenes: str | None = None  # comma-separated scene names (before the split)
    rate: float = opt.SETTINGS["LASP_RATE"].initial
    start_offset: float = opt.START_OFFSET.initial  # seconds skipped per scene
    max_frames: int = opt.MAX_FRAMES.initial  # per scene, 0 = all
    loop: int = opt.LOOP.initial  # plays of the scene list
    wait_for: str = opt.SETTINGS["LASP_WAIT_FOR"].initial  # comma-separated services to await
    wait_timeout: float = opt.WAIT_TIMEOUT.initial
    nice: int = opt.SETTINGS["LASP_REPLAYER_NICE"].initial
    realtime_priority: int = opt.SETTINGS["LASP_REPLAYER_RT_PRIORITY"].initial
    lead: float = opt.LEAD.initial  # seconds from everyone up to the first frame
    scene_gap: float = opt.SCENE_GAP.initial  # seconds between scenes
    sim_timeout: float = opt.SETTINGS["LASP_SIM_TIMEOUT"].initial  # s a member may take
    node: NodeConfig = field(default_factory=NodeConfig)


def run(cfg: Config, node_class: NodeFactory = Node) -> int:
    """Play every scene by its data timestamps, then send the end of stream
    (`node_class`: a fake node in tests, tests/helpers/fake_node.py)."""
    if not cfg.data:
        log.error("no dataroot: pass --data or set LASP_DATA")
        return 2
    try:
        scenes = cfg.scenes.split(",") if cfg.scenes else None
        ds = Dataset(cfg.data, cfg.version, split=None if scenes else cfg.split, scenes=scenes)
    except DatasetError as exc:
        log.error("%s", exc)
        return 2
    if not ds.scenes:
        log.error("no scenes to play in %s", cfg.data)
        return 2
    log.info("niceness %d", raise_priority(cfg.nice))  # before the session: threads inherit
    with node_class(cfg.node, REPLAYER, SPEC) as node:
        tm = node.telemetry
        jitter = tm.histogram("lasp_replayer_publish_jitter_seconds",
                              "How late each frame was put after its scheduled wall time")
        frames_total = tm.counter("lasp_replayer_frames_total", "Frames published")
        prepare = tm.histogram("lasp_replayer_prepare_seconds",
                               "Time to read and encode a frame before it is due")
        data_time = tm.gauge("lasp_replayer_data_time_seconds", "Data time being played")
        clock = node.serve_clock()
        frame_pub, tick_pub = node.publisher("frames"), node.publisher("ticks")
        wanted = [n.strip() for n in cfg.wait_for.split(",") if n.strip()]
        if not wait_for_services(node, wanted, cfg.wait_timeout):
            return 3
        sim = conductor(node, cfg.node.clock, cfg.sim_timeout, wanted)  # shared/simclock/
        realtime = realtime_scheduling(cfg.realtime_priority)  # the timer thread only
        played = PlaybackLog(cfg.rate)
        w_next = now_us() + int(cfg.lead * 1e6)
        try:
            for _ in range(max(1, cfg.loop)):
                for n_scene, scene in enumerate(ds.scenes):
                    frames = scene_sweeps(scene, cfg.start_offset, cfg.max_frames)
                    if not frames:
                        continue
                    epoch = Epoch(w_next, frames[0].timestamp, cfg.rate)
                    clock.set_epoch(epoch)
                    log.info("playing %s: %d frames from t=%d at rate %.2f", scene.name,
                             len(frames), frames[0].timestamp, cfg.rate)
                    for k, frame in enumerate(frames):
                        if node.stop.is_set():
                            raise KeyboardInterrupt
                        t_build = time.perf_counter()
                        due = epoch.wall(frame.timestamp)
                        payload, tick = encode_sweep(cfg.node.run, scene, frame, due,
                                                     last=k == len(frames) - 1)
                        prepare.observe(time.perf_counter() - t_build)
                        late = sleep_until(due) if sim is None else sim.arrive(due)
                        frame_pub.put_bytes(payload)
                        tick_pub.put_bytes(tick)
                        played.record(due, late, frame.timestamp, n_scene)
                        jitter.observe(late / 1e6)
                        frames_total.inc()
                        data_time.set(frame.timestamp / 1e6)
                    w_next = epoch.wall(frames[-1].timestamp) + int(cfg.scene_gap * 1e6)
        except KeyboardInterrupt:
            log.info("stopped after %d frames", played.published)
        except DatasetError as exc:
            log.error("%s", exc)
            return 2
        counts, why = played.counts(len(ds.scenes), realtime), ""
        if sim is not None:  # the last rounds, then the barrier's counts and who it dropped
            counts, why = sim.summary(counts)
        node.finish(counts, why)
        log.info("end of stream: %s", counts)
        clock.close()
    return 0
