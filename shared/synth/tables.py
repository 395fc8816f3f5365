"""Writes a generated scene as nuScenes v1.0 tables (the same JSON schema as the real dataset).

Tokens are md5 hashes of (seed, table, keys), so a seed always gives the same tokens.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from ..classes import ATTRIBUTES, CLASS_TO_CATEGORY, DETECTION_CLASSES
from ..data.tables import REQUIRED_TABLES
from ..geometry import yaw_to_quat
from .rig import Camera

VISIBILITY_LEVELS = (("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100"))


def token(*keys: object) -> str:
    return hashlib.md5("/".join(str(k) for k in keys).encode()).hexdigest()


def visibility_token(fraction: np.ndarray) -> np.ndarray:
    """nuScenes visibility bins of the visible fraction over all cameras."""
    return np.select([fraction < 0.4, fraction < 0.6, fraction < 0.8], ["1", "2", "3"], "4")


@dataclass
class TableSet:
    """The thirteen nuScenes tables being filled (the reader's required ones, and map)."""

    seed: int
    tables: dict[str, list[dict]] = field(
        default_factory=lambda: {name: [] for name in (*REQUIRED_TABLES, "map")}
    )

    def add_vocabulary(self, cams: list[Camera]) -> None:
        t = self.tables
        for cls in DETECTION_CLASSES:
            cat = CLASS_TO_CATEGORY[cls]
            t["category"].append(
                {
                    "token": token(self.seed, "category", cat),
                    "name": cat,
                    "description": f"synthetic {cls}",
                }
            )
        for name in ATTRIBUTES:
            t["attribute"].append(
                {"token": token(self.seed, "attribute", name), "name": name, "description": name}
            )
        for tok, level in VISIBILITY_LEVELS:
            t["visibility"].append(
                {
                    "token": tok,
                    "level": level,
                    "description": f"visibility of whole object is {level[1:]}%",
                }
            )
        for cam in cams:
            t["sensor"].append(
                {
                    "token": token(self.seed, "sensor", cam.channel),
                    "channel": cam.channel,
                    "modality": "camera",
                }
            )

    def add_scene(self, scene: SceneRecord) -> None:
        """Append one scene: log, map, calibration, samples, sample_data, poses, annotations."""
        t, seed, name = self.tables, self.seed, scene.name
        log_tok = token(seed, "log", name)
        t["log"].append(
            {
                "token": log_tok,
                "logfile": name,
                "vehicle": "synth-ego",
                "date_captured": "2026-01-01",
                "location": f"synth-town-{name}",
            }
        )
        t["map"].append(
            {
                "token": token(seed, "map", name),
                "log_tokens": [log_tok],
                "category": "semantic_prior",
                "filename": scene.map_filename,
            }
        )
        calib = {}
        for cam in scene.cams:
            calib[cam.channel] = token(seed, "calib", name, cam.channel)
            t["calibrated_sensor"].append(
                {
                    "token": calib[cam.channel],
                    "sensor_token": token(seed, "sensor", cam.channel),
                    "translation": cam.translation.tolist(),
                    "rotation": cam.rotation_quat.tolist(),
                    "camera_intrinsic": cam.intrinsic.tolist(),
                }
            )
        n_frames = len(scene.timestamps)
        key = np.zeros(n_frames, bool)
        key[:: scene.keyframe_every] = True
        key_idx = np.flatnonzero(key)
        sample_tok = [token(seed, "sample", name, int(f)) for f in key_idx]
        scene_tok = token(seed, "scene", name)
        for j, f in enumerate(key_idx):
            t["sample"].append(
                {
                    "token": sample_tok[j],
                    "timestamp": int(scene.timestamps[f]),
                    "scene_token": scene_tok,
                    "prev": sample_tok[j - 1] if j > 0 else "",
                    "next": sample_tok[j + 1] if j + 1 < len(key_idx) else "",
                }
            )
        t["scene"].append(
            {
                "token": scene_tok,
                "log_token": log_tok,
                "nbr_samples": len(key_idx),
                "first_sample_token": sample_tok[0],
                "last_sample_token": sample_tok[-1],
                "name": name,
                "description": scene.description,
            }
        )
        # A sweep belongs to its nearest key frame, as in nuScenes.
        nearest = key_idx[np.argmin(np.abs(np.arange(n_frames)[:, None] - key_idx[None]), axis=1)]
        key_of = {int(f): j for j, f in enumerate(key_idx)}
        ego_q = yaw_to_quat(scene.ego_yaw)
        for cam in scene.cams:
            sd_tok = [token(seed, "sample_data", name, cam.channel, f) for f in range(n_frames)]
            for f in range(n_frames):
                ego_tok = token(seed, "ego_pose", name, cam.channel, f)
                ts = int(scene.timestamps[f])
                t["ego_pose"].append(
                    {
                        "token": ego_tok,
                        "timestamp": ts,
                        "rotation": ego_q[f].tolist(),
                        "translation": [float(scene.ego_xy[f, 0]), float(scene.ego_xy[f, 1]), 0.0],
                    }
                )
                t["sample_data"].append(
                    {
                        "token": sd_tok[f],
                        "sample_token": sample_tok[key_of[int(nearest[f])]],
                        "ego_pose_token": ego_tok,
                        "calibrated_sensor_token": calib[cam.channel],
                        "timestamp": ts,
                        "fileformat": "jpg",
                        "is_key_frame": bool(key[f]),
                        "height": cam.height,
                        "width": cam.width,
                        "filename": scene.image_filename(cam.channel, f, bool(key[f])),
                        "prev": sd_tok[f - 1] if f > 0 else "",
                        "next": sd_tok[f + 1] if f + 1 < n_frames else "",
                    }
                )
        self._add_annotations(scene, key_idx, sample_tok)

    def _add_annotations(
        self, scene: SceneRecord, key_idx: np.ndarray, sample_tok: list[str]
    ) -> None:
        t, seed, name = self.tables, self.seed, scene.name
        annotated = scene.annotated[:, key_idx]  # (N, K)
        for i in np.flatnonzero(annotated.any(axis=1)):
            cls = scene.classes[i]
            inst_tok = token(seed, "instance", name, int(i))
            frames = key_idx[annotated[i]]
            ann_tok = [token(seed, "sample_annotation", name, int(i), int(f)) for f in frames]
            sample_of = {int(f): sample_tok[j] for j, f in enumerate(key_idx)}
            quat = yaw_to_quat(scene.yaw[i, frames])
            vis = visibility_token(scene.visible_fraction[i, frames])
            size = scene.size[i].tolist()
            for k, f in enumerate(frames):
                attr = int(scene.attribute[i, f])
                t["sample_annotation"].append(
                    {
                        "token": ann_tok[k],
                        "sample_token": sample_of[int(f)],
                        "instance_token": inst_tok,
                        "visibility_token": str(vis[k]),
                        "attribute_tokens": [token(seed, "attribute", ATTRIBUTES[attr])]
                        if attr >= 0
                        else [],
                        "translation": [
                            float(scene.pos[i, f, 0]),
                            float(scene.pos[i, f, 1]),
                            size[2] / 2,
                        ],
                        "size": size,
                        "rotation": quat[k].tolist(),
                        "prev": ann_tok[k - 1] if k > 0 else "",
                        "next": ann_tok[k + 1] if k + 1 < len(frames) else "",
                        "num_lidar_pts": int(scene.visible_pixels[i, f]),
                        "num_radar_pts": 0,
                    }
                )
            t["instance"].append(
                {
                    "token": inst_tok,
                    "category_token": token(seed, "category", CLASS_TO_CATEGORY[cls]),
                    "nbr_annotations": len(frames),
                    "first_annotation_token": ann_tok[0],
                    "last_annotation_token": ann_tok[-1],
                }
            )


@dataclass
class SceneRecord:
    """Everything about one generated scene that the tables need."""

    name: str
    description: str
    cams: list[Camera]
    timestamps: np.ndarray  # (F,) int64 us
    keyframe_every: int
    ego_xy: np.ndarray  # (F, 2)
    ego_yaw: np.ndarray  # (F,)
    classes: list[str]
    size: np.ndarray  # (N, 3)
    pos: np.ndarray  # (N, F, 2)
    yaw: np.ndarray  # (N, F)
    attribute: np.ndarray  # (N, F)
    annotated: np.ndarray  # (N, F) bool: within annotation range
    visible_fraction: np.ndarray  # (N, F)
    visible_pixels: np.ndarray  # (N, F) int: stands in for lidar points (none is simulated)
    map_filename: str

    def image_filename(self, channel: str, frame: int, key: bool) -> str:
        folder = "samples" if key else "sweeps"
        return f"{folder}/{channel}/{self.name}__{channel}__{int(self.timestamps[frame])}.jpg"
