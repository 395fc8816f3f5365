"""One bird's-eye-view frame: a panel per method, GT and its scored boxes around the ego.

Each panel is the ego's surroundings (±`range_m`, forward up, left to the left) with the
scored ground truth filled in green and the method's scored answer outlined in its
colour, and the answer's detection age written on it: held boxes (zero-hold) visibly
trail the green ones, predicted ones (trajectory) sit on them. All boxes of a panel are
transformed at once and drawn with one `cv2.fillPoly` / `cv2.polylines` call per kind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from lasp.shared.boxes import Boxes

from .boxes3d import footprints, heading_ticks, to_ego
from .colours import GT_RGB, bgr, method_rgb
from .scored import Answer, QueryState

FONT = cv2.FONT_HERSHEY_SIMPLEX
BACKGROUND = (28, 28, 28)
RING_BGR = (70, 70, 70)
GT_FILL_BGR = (40, 95, 45)
TEXT_BGR = (235, 235, 235)
STALE_BGR = (60, 160, 255)
EGO_LW_M = (4.8, 2.0)  # length, width


@dataclass(frozen=True)
class BevLayout:
    """Panel size and reach; a frame is a grid of panels (two columns) under a header."""

    methods: int
    panel_px: int = 400
    range_m: float = 40.0
    header_px: int = 30

    @property
    def px_per_m(self) -> float:
        return self.panel_px / (2 * self.range_m)

    @property
    def grid(self) -> tuple[int, int]:
        """(rows, columns) of panels."""
        cols = 1 if self.methods <= 1 else 2
        return math.ceil(max(self.methods, 1) / cols), cols

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of a frame in pixels."""
        rows, cols = self.grid
        return cols * self.panel_px, self.header_px + rows * self.panel_px

    @cached_property
    def background(self) -> np.ndarray:
        """An empty panel: range rings every 10 m and the ego at the centre, facing up."""
        p, s = self.panel_px, self.px_per_m
        img = np.full((p, p, 3), BACKGROUND, np.uint8)
        for r in np.arange(10.0, self.range_m + 1e-9, 10.0):
            cv2.circle(img, (p // 2, p // 2), round(r * s), RING_BGR, 1, cv2.LINE_AA)
        half_l, half_w = EGO_LW_M[0] / 2 * s, EGO_LW_M[1] / 2 * s
        c = p / 2
        ego = np.array([[c - half_w, c - half_l], [c + half_w, c - half_l],
                        [c + half_w, c + half_l], [c - half_w, c + half_l]])
        cv2.fillPoly(img, [np.round(ego).astype(np.int32)], (200, 200, 200), cv2.LINE_AA)
        return img

    def pixels(self, xy_global: np.ndarray, ego_to_global: np.ndarray) -> np.ndarray:
        """Global x, y (..., 2) to panel pixels (u right, v down), int32 for OpenCV."""
        e = to_ego(xy_global, ego_to_global)
        c, s = self.panel_px / 2, self.px_per_m
        uv = np.stack([c - e[..., 1] * s, c - e[..., 0] * s], axis=-1)
        return np.round(np.clip(uv, -4 * self.panel_px, 5 * self.panel_px)).astype(np.int32)


def draw_frame(st: QueryState, methods: list[str], layout: BevLayout,
               scene_t0_us: int) -> np.ndarray:
    """The BEV frame (H, W, 3) BGR of one query time."""
    w, h = layout.size
    out = np.zeros((h, w, 3), np.uint8)
    rows, cols = layout.grid
    p = layout.panel_px
    for k, m in enumerate(methods):
        r, c = divmod(k, cols)
        y = layout.header_px + r * p
        out[y:y + p, c * p:(c + 1) * p] = _panel(st, m, k, layout)
    secs = (st.tick.t - scene_t0_us) / 1e6
    header = f"{st.scene_name}   t = {secs:6.2f} s   green: ground truth ({len(st.gt)})"
    cv2.putText(out, header, (8, layout.header_px - 9), FONT, 0.5, TEXT_BGR, 1, cv2.LINE_AA)
    if cols > 1:
        cv2.line(out, (p, layout.header_px), (p, h), (90, 90, 90), 1)
    for r in range(1, rows):
        cv2.line(out, (0, layout.header_px + r * p), (w, layout.header_px + r * p),
                 (90, 90, 90), 1)
    return out


def _panel(st: QueryState, method: str, k: int, layout: BevLayout) -> np.ndarray:
    img = layout.background.copy()
    pose = st.ego_to_global
    gt = _near(st.gt, pose, layout)
    a = st.answers[method]
    pred = _near(a.boxes, pose, layout)
    colour = bgr(method_rgb(k))
    if len(gt):
        gt_px = layout.pixels(footprints(gt), pose)
        cv2.fillPoly(img, list(gt_px), GT_FILL_BGR, cv2.LINE_AA)
        cv2.polylines(img, list(gt_px), True, bgr(GT_RGB), 1, cv2.LINE_AA)
    if len(pred):
        cv2.polylines(img, list(layout.pixels(footprints(pred), pose)), True, colour, 2,
                      cv2.LINE_AA)
        cv2.polylines(img, list(layout.pixels(heading_ticks(pred), pose)), False, colour, 1,
                      cv2.LINE_AA)
    _caption(img, method, colour, a, len(st.gt))
    return img


def _near(boxes: Boxes, pose: np.ndarray, layout: BevLayout) -> Boxes:
    """The boxes whose centre can show in the panel (the rest are not drawn)."""
    e = to_ego(boxes.center[:, :2], pose)
    return boxes.select(np.all(np.abs(e) < layout.range_m + 10.0, axis=1))


def _caption(img: np.ndarray, method: str, colour: tuple[int, int, int], a: Answer,
             n_gt: int) -> None:
    if not a.answered:
        lines = [("no answer by the deadline", STALE_BGR)]
    else:
        age = "no detection yet" if math.isnan(a.age_ms) else f"detection age {a.age_ms:.0f} ms"
        lines = [(age + ("  (stale)" if a.stale else ""), STALE_BGR if a.stale else TEXT_BGR),
                 (f"{len(a.boxes)} boxes, {a.matched}/{n_gt} GT matched", TEXT_BGR)]
    if not math.isnan(a.latency_ms):
        lines.append((f"answer latency {a.latency_ms:.0f} ms", TEXT_BGR))
    bottom = 40 + 17 * (len(lines) - 1) + 6
    backdrop = img[:bottom, :230]  # darken behind the text so boxes do not hide it
    backdrop[:] = (backdrop * 0.35).astype(np.uint8)
    cv2.putText(img, method, (8, 20), FONT, 0.6, colour, 2, cv2.LINE_AA)
    for i, (text, c) in enumerate(lines):
        cv2.putText(img, text, (8, 40 + 17 * i), FONT, 0.45, c, 1, cv2.LINE_AA)
