"""From dataset frames (or plugin frames) and ground truth to the model's tensors, and back.

One conversion for training and streaming, so both see the same image size,
intrinsics scaling and camera extrinsics: cameras are expressed relative to the
frame's reference ego pose (each camera's own ego pose differs by a few ms of
motion), and targets live in that ego frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import torch

from ..boxes import Boxes
from ..geometry import invert_pose
from .config import ModelConfig
from .heads import encode_boxes

if TYPE_CHECKING:
    from ..data.reader import Dataset


def _to(obj: Any, device: torch.device | str, non_blocking: bool = False) -> Any:
    return replace(obj, **{f.name: getattr(obj, f.name).to(device, non_blocking=non_blocking)
                           for f in fields(obj)})


def _pinned(obj: Any) -> Any:
    """A copy in page-locked memory (for asynchronous copies to a GPU)."""
    return replace(obj, **{f.name: getattr(obj, f.name).pin_memory() for f in fields(obj)})


@dataclass(frozen=True)
class FrameBatch:
    """B frames of N cameras, as the model takes them."""

    images: torch.Tensor  # (B, N, 3, H, W) uint8 RGB at the network input size
    intrinsics: torch.Tensor  # (B, N, 3, 3) float32, for that size
    sensor_to_ego: torch.Tensor  # (B, N, 4, 4) float32, camera -> ego at the frame's time
    ego_to_global: torch.Tensor  # (B, 4, 4) float64
    timestamp: torch.Tensor  # (B,) int64 us
    reset: torch.Tensor  # (B,) bool: forget the memory before this frame (scene change)

    @property
    def batch(self) -> int:
        return self.images.shape[0]

    def to(self, device: torch.device | str, non_blocking: bool = False) -> FrameBatch:
        return _to(self, device, non_blocking)

    def pin_memory(self) -> FrameBatch:
        return _pinned(self)


def scale_intrinsics(k: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics of an image resized by sx, sy (pixel centres at integers: u' + ½ = s (u + ½))."""
    out = np.array(k, np.float64)
    out[0] *= sx
    out[1] *= sy
    out[0, 2] += 0.5 * sx - 0.5
    out[1, 2] += 0.5 * sy - 0.5
    return out


def _camera_image(cam: Any) -> np.ndarray:
    """BGR image of a reader CameraView (`load_image`) or a plugin CameraInput (`image`)."""
    return cam.load_image() if hasattr(cam, "load_image") else cam.image()


def frame_arrays(frame: Any, cfg: ModelConfig) -> dict[str, np.ndarray]:
    """One frame (reader `Frame` or plugin `FrameInput`) as numpy arrays at the input size."""
    ego = np.asarray(frame.cameras[0].ego_to_global, np.float64)
    global_to_ego = invert_pose(ego)
    images, ks, exts = [], [], []
    for cam in frame.cameras:
        img = _camera_image(cam)
        h, w = img.shape[:2]
        if (h, w) != (cfg.image_height, cfg.image_width):
            img = cv2.resize(img, (cfg.image_width, cfg.image_height), interpolation=cv2.INTER_AREA)
        images.append(img[..., ::-1].transpose(2, 0, 1))  # BGR HWC -> RGB CHW
        ks.append(scale_intrinsics(cam.intrinsic, cfg.image_width / w, cfg.image_height / h))
        exts.append(global_to_ego @ np.asarray(cam.ego_to_global) @ np.asarray(cam.sensor_to_ego))
    return {
        "images": np.ascontiguousarray(np.stack(images)),
        "intrinsics": np.stack(ks).astype(np.float32),
        "sensor_to_ego": np.stack(exts).astype(np.float32),
        "ego_to_global": ego,
        "timestamp": np.int64(frame.timestamp),
    }


def collate(items: Sequence[dict[str, np.ndarray]], reset: Sequence[bool] | None = None
            ) -> FrameBatch:
    """Stack per-frame arrays (from `frame_arrays`) into a FrameBatch."""
    return FrameBatch(
        images=torch.from_numpy(np.stack([i["images"] for i in items])),
        intrinsics=torch.from_numpy(np.stack([i["intrinsics"] for i in items])),
        sensor_to_ego=torch.from_numpy(np.stack([i["sensor_to_ego"] for i in items])),
        ego_to_global=torch.from_numpy(np.stack([i["ego_to_global"] for i in items])),
        timestamp=torch.tensor([int(i["timestamp"]) for i in items], dtype=torch.int64),
        reset=torch.tensor(list(reset) if reset is not None else [False] * len(items)),
    )


def make_batch(frames: Sequence[Any], cfg: ModelConfig, reset: Sequence[bool] | None = None
               ) -> FrameBatch:
    return collate([frame_arrays(f, cfg) for f in frames], reset)


@dataclass(frozen=True)
class FrameTargets:
    """Ground truth of one frame in its ego frame (what the loss compares against)."""

    labels: torch.Tensor  # (N,) int64
    center: torch.Tensor  # (N, 3) m
    size: torch.Tensor  # (N, 3) w, l, h
    yaw: torch.Tensor  # (N,)
    velocity: torch.Tensor  # (N, 2) m/s, NaN where unknown
    attribute: torch.Tensor  # (N,) int64, -1 for none
    traj: torch.Tensor  # (N, S, 2) future xy, ego frame
    traj_valid: torch.Tensor  # (N, S) bool

    def __len__(self) -> int:
        return len(self.labels)

    def code(self) -> torch.Tensor:
        return encode_boxes(self.center, self.size, self.yaw, torch.nan_to_num(self.velocity))

    def to(self, device: torch.device | str, non_blocking: bool = False) -> FrameTargets:
        return _to(self, device, non_blocking)

    def pin_memory(self) -> FrameTargets:
        return _pinned(self)


def targets_from_boxes(
    boxes: Boxes,
    ego_to_global: np.ndarray,
    cfg: ModelConfig,
    traj_xy: np.ndarray | None = None,
    traj_valid: np.ndarray | None = None,
) -> FrameTargets:
    """Global GT boxes (+ future global xy (N, S, 2)) -> ego-frame targets inside the range."""
    inv = invert_pose(np.asarray(ego_to_global, np.float64))
    rot = inv[:3, :3]
    centre = boxes.center @ rot.T + inv[:3, 3]
    lo, hi = np.array(cfg.pc_range[:3]), np.array(cfg.pc_range[3:])
    keep = np.all((centre >= lo) & (centre <= hi), axis=1)
    ego_heading = np.arctan2(-rot[1, 0], rot[0, 0])  # the ego's yaw in the global frame
    vel = np.concatenate([boxes.velocity, np.zeros((len(boxes), 1))], 1) @ rot.T
    n, s = len(boxes), cfg.traj_steps
    if traj_xy is None:
        traj_e = np.zeros((n, s, 2))
        valid = np.zeros((n, s), bool)
    else:
        traj_e = traj_xy @ rot[:2, :2].T + inv[:2, 3]
        valid = np.asarray(traj_valid, bool)

    def t(x: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x[keep]), dtype=dtype)

    return FrameTargets(
        labels=t(boxes.label, torch.int64), center=t(centre), size=t(boxes.size),
        yaw=t(np.arctan2(np.sin(boxes.yaw - ego_heading), np.cos(boxes.yaw - ego_heading))),
        velocity=t(vel[:, :2]), attribute=t(boxes.attribute, torch.int64),
        traj=t(traj_e), traj_valid=t(valid, torch.bool),
    )


def frame_targets(dataset: Dataset, frame: Any, cfg: ModelConfig, label_frame: Any = None,
                  visible_only: bool = False) -> FrameTargets:
    """A dataset frame's targets; with label_frame (forecast), that frame's GT in this ego frame.

    `visible_only` keeps the boxes the scorer keeps: not those with zero points (the
    scorer's rule, shared/metrics/detection.py; -1, unknown, is kept).
    """
    src = frame if label_frame is None else label_frame
    gt = dataset.ground_truth(src)
    boxes, instance = gt.boxes, gt.instance
    if visible_only:
        seen = np.asarray(gt.num_pts).reshape(-1) != 0
        boxes, instance = boxes.select(seen), instance[seen]
    xy, valid, _ = dataset.future_trajectories(
        src, instance, cfg.traj_horizon_s, cfg.traj_step_s
    )
    return targets_from_boxes(boxes, frame.ego_to_global, cfg, xy, valid)
