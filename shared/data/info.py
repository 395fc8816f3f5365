"""A summary of a dataroot for people: scenes, frames, cameras, classes, duration."""

from __future__ import annotations

from collections import Counter

import numpy as np

from ..classes import DETECTION_CLASSES
from .motion import constant_velocity_error
from .reader import Dataset


def describe(dataroot: str, version: str | None = None, motion: bool = False) -> dict:
    ds = Dataset(dataroot, version)
    tr = ds.tracks
    labels = Counter(DETECTION_CLASSES[c] for c in tr.label[tr.label >= 0])
    instances = Counter(
        DETECTION_CLASSES[c]
        for c in np.unique(np.stack([tr.instance, tr.label], 1), axis=0)[:, 1]
        if c >= 0
    )
    frames = ds.frames
    desc = {
        "dataroot": str(ds.root),
        "version": ds.version,
        "scenes": [
            {
                "name": s.name,
                "frames": len(s.frames),
                "duration_s": round(s.duration_s, 3),
                "key_frames": sum(f.is_key_frame for f in s.frames),
            }
            for s in ds.scenes
        ],
        "frames": len(frames),
        "cameras": list(ds.channels),
        "image_size": _image_size(frames),
        "duration_s": round(sum(s.duration_s for s in ds.scenes), 3),
        "annotations_per_class": dict(sorted(labels.items())),
        "instances_per_class": dict(sorted(instances.items())),
    }
    if motion:
        desc["constant_velocity_error"] = constant_velocity_error(ds)
    return desc


def _image_size(frames: list) -> list[int] | None:
    if not frames:
        return None
    img = frames[0].cameras[0].load_image()
    return [int(img.shape[1]), int(img.shape[0])]


def format_description(desc: dict) -> str:
    lines = [
        f"dataroot  {desc['dataroot']} ({desc['version']})",
        f"scenes    {len(desc['scenes'])}, frames {desc['frames']}, "
        f"duration {desc['duration_s']:.1f} s",
        f"cameras   {', '.join(desc['cameras'])}  image {desc['image_size']}",
        "",
        f"{'class':<22}{'instances':>10}{'annotations':>13}",
    ]
    for cls in DETECTION_CLASSES:
        if cls in desc["annotations_per_class"]:
            lines.append(
                f"{cls:<22}{desc['instances_per_class'].get(cls, 0):>10}"
                f"{desc['annotations_per_class'][cls]:>13}"
            )
    lines += ["", f"{'scene':<24}{'frames':>8}{'key':>6}{'seconds':>9}"]
    for s in desc["scenes"]:
        lines.append(f"{s['name']:<24}{s['frames']:>8}{s['key_frames']:>6}{s['duration_s']:>9.2f}")
    cv = desc.get("constant_velocity_error")
    if cv:
        lines += [
            "",
            f"constant-velocity error of moving agents ({cv['moving_annotations']} annotations)",
        ]
        for h, r in cv["horizons"].items():
            lines.append(
                f"  after {h}: mean {r['mean_m']} m, median {r['median_m']} m, "
                f"p90 {r['p90_m']} m, share > 0.25 m {r['share_over_0.25m']}"
            )
    return "\n".join(lines)
