"""`lasp data synth`: generate a whole synthetic dataroot, scene by scene, frames in parallel."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path as FsPath
from typing import Any

import cv2
import numpy as np

from ..classes import ATTRIBUTE_INDEX, CAMERAS
from ..progress import progress_bar
from .population import populate
from .render import DRAW_RANGE, ObjectModel, Renderer
from .rig import make_rig
from .roads import generate_network, paint_ground
from .tables import SceneRecord, TableSet
from .traffic import SimResult, simulate

FPS = 12.0
ANNOTATION_RANGE = DRAW_RANGE  # every agent that may be drawn is annotated (visible or not)
GENERATOR_VERSION = 1
T0_US = 1_700_000_000_000_000  # data clock of the first scene


@dataclass(frozen=True)
class SynthConfig:
    out: str
    scenes: int = 4
    seed: int = 0
    duration: float = 20.0
    width: int = 320
    height: int = 180
    split_val: float = 0.25
    keyframe_every: int = 1  # 1: every sweep annotated (ASAP-style 12 Hz); 6: nuScenes' 2 Hz
    version: str = "v1.0-trainval"
    workers: int = 2
    jpeg_quality: int = 90
    write_ids: bool = False  # also write instance-id masks (ids/CAM_*/...png) for checks

    def validate(self) -> None:
        problems = []
        if self.scenes < 1:
            problems.append("--scenes must be at least 1")
        if not 1.0 <= self.duration <= 600.0:
            problems.append("--duration must be between 1 and 600 seconds")
        if not (16 <= self.width <= 1600 and 16 <= self.height <= 900):
            problems.append("--width/--height must be within 16x16 .. 1600x900")
        if not 0.0 <= self.split_val < 1.0:
            problems.append("--split-val must be in [0, 1)")
        if self.keyframe_every < 1:
            problems.append("--keyframe-every must be >= 1")
        if self.workers < 1:
            problems.append("--workers must be >= 1")
        if problems:
            raise ValueError("; ".join(problems))


# The renderer of the scene being generated, inherited by forked workers (no pickling of maps).
_ACTIVE: dict = {}


def _render_frame(f: int) -> tuple[int, np.ndarray, np.ndarray]:
    """Render and write the six images of frame f; return visible and solo pixel counts."""
    job = _ACTIVE
    sim: SimResult = job["sim"]
    renderer: Renderer = job["renderer"]
    pose = np.eye(4)
    c, s = np.cos(sim.ego_yaw[f]), np.sin(sim.ego_yaw[f])
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[:2, 3] = sim.ego_pos[f]
    center = np.concatenate([sim.pos[:, f], sim.size[:, 2:3] / 2], axis=1)
    rng = np.random.default_rng([job["seed"], job["scene"], f, 7])
    images, ids, solo = renderer.render(pose, center, sim.size, sim.yaw[:, f], rng, with_ids=True)
    n = len(sim.classes)
    visible = np.zeros(n + 1, np.int64)
    for cam, img, idimg in zip(renderer.cams, images, ids, strict=True):
        key = f % job["keyframe_every"] == 0
        path = os.path.join(job["out"], job["record"].image_filename(cam.channel, f, key))
        if not cv2.imwrite(path, img, [cv2.IMWRITE_JPEG_QUALITY, job["jpeg_quality"]]):
            raise OSError(f"could not write {path}")
        visible += np.bincount(idimg.ravel(), minlength=n + 1)[: n + 1]
        if job["write_ids"]:
            id_path = os.path.join(
                job["out"], "ids", cam.channel, os.path.basename(path)[:-4] + ".png"
            )
            cv2.imwrite(id_path, idimg)
    return f, visible[1:], solo


def generate_scene(cfg: SynthConfig, k: int, tables: TableSet, bar: Any) -> dict:
    """Simulate, render and tabulate scene k; returns its statistics."""
    rng = np.random.default_rng([cfg.seed, k])
    n_frames = round(cfg.duration * FPS)
    net = generate_network(rng)
    ground = paint_ground(rng, net)
    pop = populate(rng, net, cfg.duration)
    sim = simulate(pop, n_frames, FPS)
    cams = make_rig(cfg.width, cfg.height)
    riderless = sim.attribute[:, 0] == ATTRIBUTE_INDEX["cycle.without_rider"]
    renderer = Renderer(cams, ground, ObjectModel.build(sim.classes, sim.style, riderless))
    name = f"scene-s{cfg.seed}-{k:04d}"
    start = T0_US + k * 3_600_000_000 + cfg.seed % 1000 * 86_400_000_000
    timestamps = start + np.round(np.arange(n_frames) * 1e6 / FPS).astype(np.int64)
    dist = np.linalg.norm(sim.pos - sim.ego_pos[None], axis=-1)
    map_file = f"maps/{name}.png"
    cv2.imwrite(
        os.path.join(cfg.out, map_file),
        cv2.resize(ground.image, None, fx=0.1, fy=0.1, interpolation=cv2.INTER_AREA),
    )
    record = SceneRecord(
        name=name,
        description=f"synthetic town, seed {cfg.seed}, scene {k}",
        cams=cams,
        timestamps=timestamps,
        keyframe_every=cfg.keyframe_every,
        ego_xy=sim.ego_pos,
        ego_yaw=sim.ego_yaw,
        classes=sim.classes,
        size=sim.size,
        pos=sim.pos,
        yaw=sim.yaw,
        attribute=sim.attribute,
        annotated=dist < ANNOTATION_RANGE,
        visible_fraction=np.zeros(dist.shape),
        visible_pixels=np.zeros(dist.shape, np.int64),
        map_filename=map_file,
    )
    _ACTIVE.update(
        sim=sim,
        renderer=renderer,
        seed=cfg.seed,
        scene=k,
        out=cfg.out,
        record=record,
        keyframe_every=cfg.keyframe_every,
        jpeg_quality=cfg.jpeg_quality,
        write_ids=cfg.write_ids,
    )
    frames = range(n_frames)
    if cfg.workers > 1:
        with mp.get_context("fork").Pool(cfg.workers) as pool:
            results = pool.imap_unordered(_render_frame, frames, chunksize=4)
            _collect(results, record, bar)
    else:
        _collect(map(_render_frame, frames), record, bar)
    _ACTIVE.clear()
    tables.add_scene(record)
    return {"name": name, "frames": n_frames, "agents": len(sim.classes)}


def _collect(results, record: SceneRecord, bar: Any) -> None:
    for f, visible, solo in results:
        record.visible_pixels[:, f] = visible
        record.visible_fraction[:, f] = np.where(solo > 0, visible / np.maximum(solo, 1), 0.0)
        if bar is not None:
            bar.update(1)


def generate(cfg: SynthConfig, progress: bool = True) -> dict:
    """Write the whole dataroot; returns a summary (also saved as synth.json)."""
    cfg.validate()
    out = FsPath(cfg.out)
    (out / cfg.version).mkdir(parents=True, exist_ok=True)
    (out / "maps").mkdir(exist_ok=True)
    for folder in ("samples", "sweeps") if cfg.keyframe_every > 1 else ("samples",):
        for ch in CAMERAS:
            (out / folder / ch).mkdir(parents=True, exist_ok=True)
    if cfg.write_ids:
        for ch in CAMERAS:
            (out / "ids" / ch).mkdir(parents=True, exist_ok=True)
    tables = TableSet(cfg.seed)
    tables.add_vocabulary(make_rig(cfg.width, cfg.height))
    n_frames = round(cfg.duration * FPS)
    t_start = time.perf_counter()
    scene_times = []
    with progress_bar(
        total=cfg.scenes * n_frames,
        unit="frame",
        desc="synth",
        disable=not progress,
        dynamic_ncols=True,
        mininterval=0.2 if sys.stderr.isatty() else 10.0,  # a log file gets a line per 10 s
    ) as bar:
        for k in range(cfg.scenes):
            t0 = time.perf_counter()
            generate_scene(cfg, k, tables, bar)
            scene_times.append(time.perf_counter() - t0)
    for name, rows in tables.tables.items():
        with open(out / cfg.version / f"{name}.json", "w") as fh:
            json.dump(rows, fh, indent=1)
    names = [s["name"] for s in tables.tables["scene"]]
    n_val = min(round(cfg.scenes * cfg.split_val), cfg.scenes - 1)
    if cfg.split_val > 0 and cfg.scenes >= 2:
        n_val = max(n_val, 1)
    splits = {"train": names[: cfg.scenes - n_val], "val": names[cfg.scenes - n_val :]}
    with open(out / "splits.json", "w") as fh:
        json.dump(splits, fh, indent=1)
    categories = {c["token"]: c["name"] for c in tables.tables["category"]}
    inst_cat = {i["token"]: categories[i["category_token"]] for i in tables.tables["instance"]}
    summary = {
        "generator_version": GENERATOR_VERSION,
        "config": asdict(cfg),
        "seconds_total": round(time.perf_counter() - t_start, 2),
        "seconds_per_scene": [round(s, 2) for s in scene_times],
        "splits": splits,
        "annotations_per_category": dict(
            Counter(inst_cat[a["instance_token"]] for a in tables.tables["sample_annotation"])
        ),
        "instances_per_category": dict(Counter(inst_cat.values())),
    }
    with open(out / "synth.json", "w") as fh:
        json.dump(summary, fh, indent=1)
    return summary
