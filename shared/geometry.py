"""Rigid-body maths shared by every part: quaternions, poses, boxes, projection.

Quaternions are (w, x, y, z) as in the nuScenes tables. All functions take
batches (leading dimensions) and are vectorised with numpy.
"""

from __future__ import annotations

import numpy as np


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from unit quaternions (..., 4) in w, x, y, z order."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    m = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return m.reshape((*q.shape[:-1], 3, 3))


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4), w >= 0, from rotation matrices (..., 3, 3)."""
    m = np.asarray(m, dtype=np.float64)
    flat = m.reshape(-1, 3, 3)
    tr = np.trace(flat, axis1=1, axis2=2)
    # Shepperd's method: pick the numerically largest of 4 candidate divisors.
    cand = np.stack(
        [tr, flat[:, 0, 0], flat[:, 1, 1], flat[:, 2, 2]], axis=1
    )
    k = np.argmax(cand, axis=1)
    q = np.empty((flat.shape[0], 4))
    r = flat
    s0 = np.sqrt(np.maximum(1.0 + tr, 1e-12)) * 2
    s1 = np.sqrt(np.maximum(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2], 1e-12)) * 2
    s2 = np.sqrt(np.maximum(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2], 1e-12)) * 2
    s3 = np.sqrt(np.maximum(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1], 1e-12)) * 2
    options = [
        np.stack([0.25 * s0, (r[:, 2, 1] - r[:, 1, 2]) / s0,
                  (r[:, 0, 2] - r[:, 2, 0]) / s0, (r[:, 1, 0] - r[:, 0, 1]) / s0], 1),
        np.stack([(r[:, 2, 1] - r[:, 1, 2]) / s1, 0.25 * s1,
                  (r[:, 0, 1] + r[:, 1, 0]) / s1, (r[:, 0, 2] + r[:, 2, 0]) / s1], 1),
        np.stack([(r[:, 0, 2] - r[:, 2, 0]) / s2, (r[:, 0, 1] + r[:, 1, 0]) / s2,
                  0.25 * s2, (r[:, 1, 2] + r[:, 2, 1]) / s2], 1),
        np.stack([(r[:, 1, 0] - r[:, 0, 1]) / s3, (r[:, 0, 2] + r[:, 2, 0]) / s3,
                  (r[:, 1, 2] + r[:, 2, 1]) / s3, 0.25 * s3], 1),
    ]
    for i, opt in enumerate(options):
        q[k == i] = opt[k == i]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape((*m.shape[:-2], 4))


def yaw_to_quat(yaw: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) of rotations by yaw (rad) about +z."""
    yaw = np.asarray(yaw, dtype=np.float64)
    half = yaw / 2
    zeros = np.zeros_like(half)
    return np.stack([np.cos(half), zeros, zeros, np.sin(half)], axis=-1)


def quat_to_yaw(q: np.ndarray) -> np.ndarray:
    """Yaw (rad, in [-pi, pi]) of the x axis of each rotation, as the devkit's quaternion_yaw."""
    m = quat_to_matrix(q)
    return np.arctan2(m[..., 1, 0], m[..., 0, 0])


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles mapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Spherical interpolation between quaternions (..., 4) at fractions u (...)."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # shortest path
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    small = sin_t < 1e-6
    safe = np.where(small, 1.0, sin_t)
    w0 = np.where(small, 1 - u, np.sin((1 - u) * theta) / safe)
    w1 = np.where(small, u, np.sin(u * theta) / safe)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def make_pose(rotation_quat: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transforms (..., 4, 4) from quaternions and translations."""
    r = quat_to_matrix(rotation_quat)
    t = np.asarray(translation, dtype=np.float64)
    out = np.zeros((*r.shape[:-2], 4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4), without a general matrix inverse."""
    r = pose[..., :3, :3]
    t = pose[..., :3, 3]
    out = np.zeros_like(pose)
    rt = np.swapaxes(r, -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t)
    out[..., 3, 3] = 1.0
    return out


def box_corners(center: np.ndarray, size: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Corners (N, 8, 3) of yawed boxes; size is (w, l, h) as in nuScenes.

    Order: the 4 bottom corners counter-clockwise from front-left, then the 4 top ones.
    """
    center = np.asarray(center, dtype=np.float64).reshape(-1, 3)
    size = np.asarray(size, dtype=np.float64).reshape(-1, 3)
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    w, l, h = size[:, 0], size[:, 1], size[:, 2]
    sx = np.array([1, -1, -1, 1, 1, -1, -1, 1], dtype=np.float64)
    sy = np.array([1, 1, -1, -1, 1, 1, -1, -1], dtype=np.float64)
    sz = np.array([-1, -1, -1, -1, 1, 1, 1, 1], dtype=np.float64)
    local = np.stack(
        [sx[None] * l[:, None] / 2, sy[None] * w[:, None] / 2, sz[None] * h[:, None] / 2],
        axis=-1,
    )
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y, local[..., 2]], axis=-1) + center[:, None, :]


def project_points(
    points_cam: np.ndarray, intrinsic: np.ndarray, min_depth: float = 1e-3
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (..., 2) of camera-frame points, and a mask of those in front."""
    z = points_cam[..., 2]
    in_front = z > min_depth
    zs = np.where(in_front, z, 1.0)
    uvw = points_cam @ np.asarray(intrinsic, dtype=np.float64).T
    return uvw[..., :2] / zs[..., None], in_front
