"""Rendering of the synthetic world with OpenCV: ground by homography, objects as shaded solids.

The ground plane is warped from the painted ground map with the camera's
ground homography (fine map near, coarse map far, haze towards the horizon);
objects are drawn back to front (painter's algorithm) with back faces culled and
faces clipped at the near plane. An instance-id image is drawn with the same
polygons, so visibility and the annotation-consistency test use exactly what
was drawn.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .rig import Camera
from .roads import GRASS, GroundMap
from .shapes import part_colours, parts_for, template_corners

NEAR = 0.15  # metres: near clipping plane
DRAW_RANGE = 100.0  # objects farther than this from the ego are neither drawn nor annotated
SUN = np.array([0.35, 0.25, 0.9]) / np.linalg.norm([0.35, 0.25, 0.9])
SKY_TOP = np.array([200, 140, 90], np.float32)  # BGR
SKY_HORIZON = np.array([235, 220, 205], np.float32)
_FACES = np.array(
    [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
)


@dataclass
class ObjectModel:
    """The solids of every agent in the scene, built once (parts are fixed per agent)."""

    unit_corners: np.ndarray  # (P, 8, 3) in box fractions
    owner: np.ndarray  # (P,) agent index
    colour: np.ndarray  # (P, 3) BGR
    local_normal: np.ndarray  # (P, 6, 3) outward face normals in box fractions' frame

    @classmethod
    def build(cls, classes: list[str], style: np.ndarray, riderless: np.ndarray) -> ObjectModel:
        corners, owner, colour = [], [], []
        for i, c in enumerate(classes):
            parts = parts_for(c, bool(riderless[i]))
            corners.append(template_corners(parts))
            owner.extend([i] * len(parts))
            colour.append(part_colours(c, int(style[i]), [p[-1] for p in parts]))
        unit = np.concatenate(corners) if corners else np.zeros((0, 8, 3))
        return cls(
            unit,
            np.asarray(owner, np.int64),
            np.concatenate(colour) if colour else np.zeros((0, 3)),
            _outward_normals(unit),
        )


def _outward_normals(unit: np.ndarray) -> np.ndarray:
    faces = unit[:, _FACES]  # (P, 6, 4, 3)
    n = np.cross(faces[:, :, 1] - faces[:, :, 0], faces[:, :, 3] - faces[:, :, 0])
    centre = unit.mean(axis=1)[:, None]
    outward = np.sum(n * (faces.mean(axis=2) - centre), axis=-1, keepdims=True) < 0
    n = np.where(outward, -n, n)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


class CameraBackground:
    """Per-camera constants: sky, ground distance per pixel and the blend weights they imply.

    The ego never pitches or rolls, so these depend only on the camera, not the frame.
    """

    def __init__(self, cam: Camera) -> None:
        self.cam = cam
        u, v = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
        rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(cam.intrinsic).T
        rays_ego = rays @ cam.ego_from_cam[:3, :3].T
        height = cam.ego_from_cam[2, 3]
        down = -rays_ego[..., 2]
        hits = down > 1e-4
        dist = np.where(
            hits,
            height / np.where(hits, down, 1) * np.linalg.norm(rays_ego[..., :2], axis=-1),
            np.inf,
        )
        self.ground = (dist < 400)[..., None].astype(np.float32)
        self.far = np.clip((dist - 10.0) / 25.0, 0, 1)[..., None].astype(np.float32)
        self.haze = np.clip((dist - 35.0) / 220.0, 0, 0.85)[..., None].astype(np.float32)
        elev = np.clip(rays_ego[..., 2] / np.linalg.norm(rays_ego, axis=-1), 0, 1)[..., None]
        self.sky = (SKY_HORIZON + (SKY_TOP - SKY_HORIZON) * np.sqrt(elev / 0.5).clip(0, 1)).astype(
            np.float32
        )


class Renderer:
    """Draws the six camera images (and instance-id images) of any frame of a scene."""

    def __init__(self, cams: list[Camera], ground: GroundMap, model: ObjectModel) -> None:
        self.cams = cams
        self.ground = ground
        self.coarse = cv2.resize(ground.image, None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA)
        self.backgrounds = [CameraBackground(c) for c in cams]
        self.model = model

    def background(self, cam_index: int, cam_from_global: np.ndarray) -> np.ndarray:
        """Sky and warped ground for one camera pose (float32 BGR)."""
        bg = self.backgrounds[cam_index]
        cam = self.cams[cam_index]
        plane = cam.intrinsic @ cam_from_global[:3][:, [0, 1, 3]]  # image <- ground (x, y, 1)
        ground_from_map = np.linalg.inv(self.ground.map_from_ground())
        size = (cam.width, cam.height)
        fine = cv2.warpPerspective(
            self.ground.image,
            plane @ ground_from_map,
            size,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=GRASS,
        )
        scale = np.diag([4.0, 4.0, 1.0])
        coarse = cv2.warpPerspective(
            self.coarse,
            plane @ ground_from_map @ scale,
            size,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=GRASS,
        )
        g = fine.astype(np.float32) * (1 - bg.far) + coarse.astype(np.float32) * bg.far
        g = g * (1 - bg.haze) + SKY_HORIZON * bg.haze
        return g * bg.ground + bg.sky * (1 - bg.ground)

    def render(
        self,
        global_from_ego: np.ndarray,
        center: np.ndarray,
        size: np.ndarray,
        yaw: np.ndarray,
        rng: np.random.Generator | None = None,
        with_ids: bool = False,
    ) -> tuple[list[np.ndarray], list[np.ndarray] | None, np.ndarray]:
        """Images (uint8 BGR) per camera, optional id images (0 = none, i+1 = agent i),
        and the pixel count per agent summed over cameras as drawn alone (for visibility)."""
        m = self.model
        n = len(center)
        solo_area = np.zeros(n, np.int64)
        near = np.linalg.norm(center[:, :2] - global_from_ego[:2, 3], axis=1) < DRAW_RANGE
        parts = np.flatnonzero(near[m.owner])
        owner = m.owner[parts]
        # Parts in the global frame: scale box fractions by (l, w, h), rotate by yaw, translate.
        lwh = size[owner][:, [1, 0, 2]]
        local = m.unit_corners[parts] * lwh[:, None]
        local[..., 2] -= size[owner][:, None, 2] / 2
        c, s = np.cos(yaw[owner])[:, None], np.sin(yaw[owner])[:, None]
        world = (
            np.stack(
                [
                    c * local[..., 0] - s * local[..., 1],
                    s * local[..., 0] + c * local[..., 1],
                    local[..., 2],
                ],
                -1,
            )
            + center[owner][:, None]
        )
        n_local = m.local_normal[parts] / lwh[:, None]  # normals transform by inverse scale
        n_world = np.stack(
            [
                c * n_local[..., 0] - s * n_local[..., 1],
                s * n_local[..., 0] + c * n_local[..., 1],
                n_local[..., 2],
            ],
            -1,
        )
        n_world /= np.maximum(np.linalg.norm(n_world, axis=-1, keepdims=True), 1e-12)
        shade = 0.5 + 0.5 * np.clip(n_world @ SUN, 0, 1)  # (P, 6)
        face_colour = m.colour[parts][:, None] * shade[..., None]
        images, ids = [], [] if with_ids else None
        for k, cam in enumerate(self.cams):
            cam_from_global = np.linalg.inv(global_from_ego @ cam.ego_from_cam)
            img = self.background(k, cam_from_global)
            pts_cam = world @ cam_from_global[:3, :3].T + cam_from_global[:3, 3]
            normals = n_world @ cam_from_global[:3, :3].T
            idimg = np.zeros((cam.height, cam.width), np.uint16)
            canvas = img
            self._draw_parts(canvas, idimg, cam, pts_cam, normals, face_colour, owner, solo_area)
            if rng is not None:
                canvas = (
                    canvas * rng.uniform(0.94, 1.06)
                    + rng.standard_normal(canvas.shape, dtype=np.float32) * 3.0
                )
            images.append(np.clip(canvas, 0, 255).astype(np.uint8))
            if with_ids:
                ids.append(idimg)
        return images, ids, solo_area

    def _draw_parts(self, img, idimg, cam, pts_cam, normals, face_colour, owner, solo_area) -> None:
        faces = pts_cam[:, _FACES]  # (P, 6, 4, 3)
        centroid = faces.mean(axis=2)
        front = np.sum(normals * centroid, axis=-1) < 0
        z = faces[..., 2]
        some_in_front = (z > NEAR).any(axis=-1)
        uv, _ = _project(faces, cam.intrinsic)
        inside = (
            (uv[..., 0].max(-1) >= 0)
            & (uv[..., 0].min(-1) < cam.width)
            & (uv[..., 1].max(-1) >= 0)
            & (uv[..., 1].min(-1) < cam.height)
        )
        clipped = (z <= NEAR).any(axis=-1)
        draw = front & some_in_front & (inside | clipped)
        pi, fi = np.nonzero(draw)
        if len(pi) == 0:
            return
        obj = owner[pi]
        obj_dist = np.linalg.norm(pts_cam.mean(axis=1), axis=-1)  # per part
        bins = int(owner.max()) + 1
        order_obj = np.bincount(owner, obj_dist, bins) / np.maximum(
            np.bincount(owner, None, bins), 1
        )
        face_dist = np.linalg.norm(centroid[pi, fi], axis=-1)
        order = np.lexsort((-face_dist, -order_obj[obj]))
        # Fixed-point polygons and colours for every face at once; only near-clipped faces differ.
        fixed = np.round(np.clip(uv[pi, fi], -1e5, 1e5) * 16).astype(np.int32)
        colours = face_colour[pi, fi].tolist()
        ids = (owner[pi] + 1).tolist()
        polys = []
        for j in order:
            if clipped[pi[j], fi[j]]:
                poly3 = _clip_near(faces[pi[j], fi[j]])
                if len(poly3) < 3:
                    polys.append(None)
                    continue
                poly = poly3 @ cam.intrinsic.T
                pts = np.round(np.clip(poly[:, :2] / poly[:, 2:3], -1e5, 1e5) * 16).astype(np.int32)
            else:
                pts = fixed[j]
            polys.append(pts)
            cv2.fillConvexPoly(img, pts, colours[j], cv2.LINE_AA, 4)
            cv2.fillConvexPoly(idimg, pts, ids[j], cv2.LINE_8, 4)
        # Each agent drawn alone: its pixel count over this camera.
        scratch = np.zeros((cam.height, cam.width), np.uint8)
        by_obj: dict[int, list[np.ndarray]] = {}
        for j, pts in zip(order, polys, strict=True):
            if pts is not None:
                by_obj.setdefault(int(obj[j]), []).append(pts)
        for o, plist in by_obj.items():
            allpts = np.concatenate(plist) // 16
            x0, y0 = np.clip(allpts.min(0), 0, [cam.width, cam.height])
            x1, y1 = np.clip(allpts.max(0) + 2, 0, [cam.width, cam.height])
            if x1 <= x0 or y1 <= y0:
                continue
            roi = scratch[y0:y1, x0:x1]
            roi[:] = 0
            shift = np.array([x0, y0], np.int32) * 16
            for pts in plist:
                cv2.fillConvexPoly(roi, pts - shift, 1, cv2.LINE_8, 4)
            solo_area[o] += int(roi.sum())


def _project(points: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    z = points[..., 2]
    ok = z > NEAR
    zs = np.where(ok, z, 1.0)
    uvw = points @ k.T
    return uvw[..., :2] / zs[..., None], ok


def _clip_near(poly: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a 3D polygon against the plane z = NEAR."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        a_in, b_in = a[2] > NEAR, b[2] > NEAR
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (NEAR - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.asarray(out).reshape(-1, 3)
