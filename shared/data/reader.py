"""`Dataset`: any nuScenes-layout dataroot as time-ordered multi-camera frames with ground truth.

The index (tables, frames per scene, annotation tracks) is built once when the
dataset is opened; images are read only when a frame's camera asks for them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..boxes import Boxes
from ..classes import CAMERAS
from ..geometry import quat_to_yaw
from .errors import DatasetError
from .frames import Frame, build_frames
from .tables import Tables, find_version
from .tracks import TrackTable, build_tracks


@dataclass(frozen=True)
class GroundTruth:
    """Ground-truth boxes of one frame (detection classes only) and what identifies them."""

    boxes: Boxes  # score 1
    instance: np.ndarray  # (N,) int64 index into Dataset.tracks.instance_tokens
    num_pts: np.ndarray  # (N,) lidar + radar points (visible pixels in the synthetic world)
    visibility: np.ndarray  # (N,) nuScenes visibility level 1..4
    interpolated: bool  # False where the frame is annotated, True between key frames


@dataclass(frozen=True)
class SceneInfo:
    token: str
    name: str
    frames: list[Frame]

    @property
    def duration_s(self) -> float:
        return (self.frames[-1].timestamp - self.frames[0].timestamp) / 1e6 if self.frames else 0.0


class Dataset:
    """A nuScenes-layout dataroot (real or synthetic) opened for reading."""

    def __init__(
        self,
        dataroot: str | Path,
        version: str | None = None,
        split: str | None = None,
        scenes: list[str] | None = None,
        channels: tuple[str, ...] = CAMERAS,
    ) -> None:
        self.root = Path(dataroot)
        self.version = version or find_version(self.root)
        self.tables = Tables(self.root, self.version)
        self.channels = channels
        wanted = self._scene_names(split, scenes)
        self.scenes: list[SceneInfo] = []
        sample_position: dict[str, int] = {}
        for scene in self.tables.rows["scene"]:
            sample_position.update(self._sample_chain(scene))
            if wanted is None or scene["name"] in wanted:
                frames = build_frames(self.tables, self.root, scene, channels)
                self.scenes.append(SceneInfo(scene["token"], scene["name"], frames))
        if wanted is not None:
            unknown = sorted(set(wanted) - {s.name for s in self.scenes})
            if unknown:
                raise DatasetError(f"{self.root}: no scenes named {unknown}")
        self.tracks: TrackTable = build_tracks(self.tables, sample_position)
        self._frame_by_time = {
            (f.scene_token, f.timestamp): f for s in self.scenes for f in s.frames
        }

    # -- structure
    def _scene_names(self, split: str | None, scenes: list[str] | None) -> set[str] | None:
        if scenes is not None:
            return set(scenes)
        if split is None:
            return None
        path = self.root / "splits.json"
        if not path.is_file():
            raise DatasetError(
                f"{path}: no split file; pass scene names instead of split={split!r}"
            )
        try:
            splits = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{path}: broken JSON at line {exc.lineno}: {exc.msg}") from None
        if split not in splits:
            raise DatasetError(f"{path}: no split {split!r} (has {sorted(splits)})")
        return set(splits[split])

    def _sample_chain(self, scene: dict) -> dict[str, int]:
        """Position of each sample in its scene's prev/next chain."""
        out, token, k = {}, scene["first_sample_token"], 0
        while token:
            out[token] = k
            token = self.tables.get("sample", token)["next"]
            k += 1
        return out

    @property
    def frames(self) -> list[Frame]:
        """All frames of the selected scenes, scene by scene in time order."""
        return [f for s in self.scenes for f in s.frames]

    def frame_at(self, scene_token: str, timestamp: int) -> Frame:
        try:
            return self._frame_by_time[(scene_token, int(timestamp))]
        except KeyError:
            raise DatasetError(
                f"{self.root}: no frame at t={timestamp} in scene {scene_token}"
            ) from None

    # -- ground truth
    def ground_truth(self, frame: Frame, detection_classes_only: bool = True) -> GroundTruth:
        """Exact boxes where the frame is annotated, else interpolated between key frames."""
        tr = self.tracks
        sample = self.tables.index["sample"].get(frame.sample_token, -1)
        exact = (
            frame.is_key_frame
            and self.tables.rows["sample"][sample]["timestamp"] == frame.timestamp
        )
        if exact:
            idx = tr.at_sample(sample)
            res = {
                "translation": tr.translation[idx],
                "yaw": quat_to_yaw(tr.rotation[idx]),
                "size": tr.size[idx],
                "label": tr.label[idx],
                "attribute": tr.attribute[idx],
                "velocity": tr.velocity[idx],
                "num_pts": tr.num_pts[idx],
                "visibility": tr.visibility[idx],
            }
            instance = tr.instance[idx]
        else:
            instance = self._instances_near(frame)
            res = tr.interpolate(instance, np.full(len(instance), frame.timestamp))
            keep = res.pop("valid")
            res = {k: v[keep] for k, v in res.items()}
            instance = instance[keep]
        keep = res["label"] >= 0 if detection_classes_only else np.ones(len(instance), bool)
        n = int(keep.sum())
        boxes = Boxes(
            center=res["translation"][keep].reshape(n, 3),
            size=res["size"][keep].reshape(n, 3),
            yaw=res["yaw"][keep].reshape(n),
            velocity=res["velocity"][keep].reshape(n, 2),
            label=np.maximum(res["label"][keep], 0).astype(np.int64).reshape(n),
            score=np.ones(n),
            attribute=res["attribute"][keep].astype(np.int64).reshape(n),
        )
        return GroundTruth(
            boxes,
            instance[keep],
            res["num_pts"][keep],
            res["visibility"][keep],
            interpolated=not exact,
        )

    def _instances_near(self, frame: Frame) -> np.ndarray:
        """Instances annotated in the key frames around a sweep (candidates to interpolate)."""
        scene = next(s for s in self.scenes if s.token == frame.scene_token)
        before = [f for f in scene.frames[: frame.index + 1] if f.is_key_frame]
        after = [f for f in scene.frames[frame.index :] if f.is_key_frame]
        if not before or not after:
            return np.zeros(0, np.int64)
        s0 = self.tables.index["sample"][before[-1].sample_token]
        s1 = self.tables.index["sample"][after[0].sample_token]
        inst0 = self.tracks.instance[self.tracks.at_sample(s0)]
        inst1 = self.tracks.instance[self.tracks.at_sample(s1)]
        return np.intersect1d(inst0, inst1)

    def future_trajectories(
        self, frame: Frame, instance: np.ndarray, horizon_s: float = 2.0, step_s: float = 0.5
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Future global xy (N, S, 2) of instances after the frame, validity (N, S), times (S,)."""
        steps = np.arange(1, round(horizon_s / step_s) + 1) * step_s
        xy, valid = self.tracks.future(instance, np.full(len(instance), frame.timestamp), steps)
        return xy, valid, steps
