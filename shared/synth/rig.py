"""The six-camera rig, placed and aimed like nuScenes' (values read off its calibration)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import matrix_to_quat

NUSCENES_WIDTH, NUSCENES_HEIGHT = 1600, 900

# channel: (x, y, z in the ego frame (m), yaw of the optical axis (deg), fx, cx, cy at 1600x900)
_RIG = {
    "CAM_FRONT": ((1.70, 0.02, 1.51), 0.0, 1266.4, 816.3, 491.5),
    "CAM_FRONT_RIGHT": ((1.55, -0.49, 1.50), -55.0, 1260.8, 807.9, 495.3),
    "CAM_FRONT_LEFT": ((1.52, 0.49, 1.51), 55.0, 1272.6, 826.6, 479.8),
    "CAM_BACK": ((0.03, 0.00, 1.57), 180.0, 809.2, 829.2, 481.8),
    "CAM_BACK_LEFT": ((1.04, 0.48, 1.56), 110.0, 1256.7, 792.1, 492.8),
    "CAM_BACK_RIGHT": ((1.03, -0.48, 1.59), -110.0, 1259.5, 807.3, 501.2),
}


@dataclass(frozen=True)
class Camera:
    channel: str
    width: int
    height: int
    intrinsic: np.ndarray  # (3, 3)
    ego_from_cam: np.ndarray  # (4, 4); camera axes x right, y down, z forward

    @property
    def rotation_quat(self) -> np.ndarray:
        return matrix_to_quat(self.ego_from_cam[:3, :3])

    @property
    def translation(self) -> np.ndarray:
        return self.ego_from_cam[:3, 3]


def make_rig(width: int, height: int) -> list[Camera]:
    """Cameras with intrinsics scaled from nuScenes' 1600x900 to width x height."""
    if width < 16 or height < 16:
        raise ValueError(f"image size {width}x{height} is too small (at least 16x16)")
    sx, sy = width / NUSCENES_WIDTH, height / NUSCENES_HEIGHT
    cams = []
    for channel, (t, yaw_deg, f, cx, cy) in _RIG.items():
        yaw = np.deg2rad(yaw_deg)
        z_axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        x_axis = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
        y_axis = np.array([0.0, 0.0, -1.0])
        pose = np.eye(4)
        pose[:3, :3] = np.stack([x_axis, y_axis, z_axis], axis=1)
        pose[:3, 3] = t
        k = np.array([[f * sx, 0, cx * sx], [0, f * sy, cy * sy], [0, 0, 1.0]])
        cams.append(Camera(channel, width, height, k, pose))
    return cams
