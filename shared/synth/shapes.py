"""What each class looks like: a few coloured solids inside its annotation box.

Every part lies inside the box (x forward in [-l/2, l/2], y left in [-w/2, w/2],
z up in [0, h]), so whatever is drawn is covered by the annotation. A part is a
cuboid, or a frustum when its top is scaled down (cones).
"""

from __future__ import annotations

import numpy as np

# A part: x0, x1, y0, y1, z0, z1 as fractions of (l, w, h) around the box centre
# (x, y in [-0.5, 0.5], z in [0, 1]), bottom and top scale, colour slot.
Part = tuple[float, float, float, float, float, float, float, float, str]

BLACK, TYRE = (30, 30, 30), (25, 25, 28)
GLASS = (95, 70, 55)
CAR_PAINT = [
    (235, 235, 235),
    (190, 190, 195),
    (35, 35, 40),
    (40, 40, 190),
    (150, 80, 30),
    (60, 110, 40),
    (60, 170, 220),
    (120, 120, 125),
    (30, 60, 120),
]
CARGO = [(225, 225, 225), (180, 185, 190), (60, 90, 160), (40, 120, 200)]
BUS_PAINT = [(40, 40, 200), (200, 120, 40), (235, 235, 235), (40, 160, 230)]
SHIRT = [
    (60, 60, 200),
    (200, 80, 60),
    (50, 160, 60),
    (220, 220, 220),
    (40, 40, 40),
    (30, 180, 230),
    (150, 60, 150),
]
PANTS = [(60, 40, 30), (40, 40, 40), (120, 100, 80), (90, 60, 40)]
SKIN = [(140, 170, 220), (90, 120, 170), (60, 80, 120)]

_WHEELS: list[Part] = [
    (x0, x1, y0, y1, 0.0, 0.28, 1, 1, "tyre")
    for x0, x1 in ((0.22, 0.38), (-0.38, -0.22))
    for y0, y1 in ((0.36, 0.5), (-0.5, -0.36))
]

TEMPLATES: dict[str, list[Part]] = {
    "car": [
        (-0.5, 0.5, -0.5, 0.5, 0.28, 0.6, 1, 1, "paint"),
        (-0.3, 0.22, -0.46, 0.46, 0.6, 0.93, 1, 1, "glass"),
        (-0.28, 0.2, -0.44, 0.44, 0.93, 1.0, 1, 1, "paint"),
        *_WHEELS,
    ],
    "truck": [
        (0.24, 0.5, -0.48, 0.48, 0.15, 0.5, 1, 1, "paint"),
        (0.26, 0.5, -0.46, 0.46, 0.5, 0.74, 1, 1, "glass"),
        (-0.5, 0.22, -0.5, 0.5, 0.15, 1.0, 1, 1, "cargo"),
        *[
            (x0, x1, y0, y1, 0.0, 0.15, 1, 1, "tyre")
            for x0, x1 in ((0.3, 0.42), (-0.42, -0.28))
            for y0, y1 in ((0.35, 0.5), (-0.5, -0.35))
        ],
    ],
    "bus": [
        (-0.5, 0.5, -0.5, 0.5, 0.1, 0.45, 1, 1, "paint"),
        (-0.5, 0.5, -0.49, 0.49, 0.45, 0.82, 1, 1, "glass"),
        (-0.5, 0.5, -0.5, 0.5, 0.82, 1.0, 1, 1, "paint"),
        *[
            (x0, x1, y0, y1, 0.0, 0.1, 1, 1, "tyre")
            for x0, x1 in ((0.28, 0.38), (-0.38, -0.28))
            for y0, y1 in ((0.36, 0.5), (-0.5, -0.36))
        ],
    ],
    "trailer": [
        (-0.5, 0.44, -0.5, 0.5, 0.22, 1.0, 1, 1, "cargo"),
        (0.44, 0.5, -0.1, 0.1, 0.22, 0.3, 1, 1, "dark"),
        *[
            (x0, x1, y0, y1, 0.0, 0.22, 1, 1, "tyre")
            for x0, x1 in ((-0.42, -0.34), (-0.3, -0.22))
            for y0, y1 in ((0.34, 0.5), (-0.5, -0.34))
        ],
    ],
    "construction_vehicle": [
        (-0.5, 0.1, -0.5, 0.5, 0.0, 0.2, 1, 1, "tyre"),
        (-0.5, 0.1, -0.48, 0.48, 0.2, 0.55, 1, 1, "paint"),
        (-0.35, 0.02, -0.4, 0.4, 0.55, 1.0, 1, 1, "glass"),
        (0.1, 0.42, -0.08, 0.08, 0.32, 0.46, 1, 1, "paint"),
        (0.42, 0.5, -0.4, 0.4, 0.0, 0.32, 1, 1, "dark"),
    ],
    "pedestrian": [
        (-0.15, 0.15, -0.3, 0.3, 0.0, 0.47, 1, 1, "pants"),
        (-0.25, 0.25, -0.45, 0.45, 0.47, 0.83, 1, 1, "shirt"),
        (-0.13, 0.13, -0.18, 0.18, 0.84, 1.0, 1, 1, "skin"),
    ],
    "bicycle": [
        (0.22, 0.5, -0.06, 0.06, 0.0, 0.52, 1, 1, "tyre"),
        (-0.5, -0.22, -0.06, 0.06, 0.0, 0.52, 1, 1, "tyre"),
        (-0.22, 0.22, -0.07, 0.07, 0.3, 0.5, 1, 1, "paint"),
        (-0.25, 0.08, -0.4, 0.4, 0.52, 0.84, 1, 1, "shirt"),
        (-0.17, 0.0, -0.2, 0.2, 0.85, 1.0, 1, 1, "skin"),
    ],
    "motorcycle": [
        (0.25, 0.5, -0.12, 0.12, 0.0, 0.42, 1, 1, "tyre"),
        (-0.5, -0.25, -0.12, 0.12, 0.0, 0.42, 1, 1, "tyre"),
        (-0.3, 0.3, -0.35, 0.35, 0.22, 0.52, 1, 1, "paint"),
        (-0.25, 0.1, -0.45, 0.45, 0.52, 0.84, 1, 1, "shirt"),
        (-0.18, 0.02, -0.22, 0.22, 0.85, 1.0, 1, 1, "skin"),
    ],
    "traffic_cone": [
        (-0.5, 0.5, -0.5, 0.5, 0.0, 0.06, 1, 1, "dark"),
        (-0.4, 0.4, -0.4, 0.4, 0.06, 0.5, 1.0, 0.55, "orange"),
        (-0.22, 0.22, -0.22, 0.22, 0.5, 0.68, 1.0, 0.75, "white"),
        (-0.165, 0.165, -0.165, 0.165, 0.68, 1.0, 1.0, 0.3, "orange"),
    ],
    "barrier": [
        (-0.5, 0.5, -0.5, -0.4, 0.0, 0.35, 1, 1, "dark"),
        (-0.5, 0.5, 0.4, 0.5, 0.0, 0.35, 1, 1, "dark"),
        *[
            (
                -0.2,
                0.2,
                -0.5 + k * 0.2,
                -0.3 + k * 0.2,
                0.35,
                1.0,
                1,
                1,
                "red" if k % 2 == 0 else "white",
            )
            for k in range(5)
        ],
    ],
}

# Riderless cycles (parked) keep only wheels and frame.
RIDERLESS = {cls: TEMPLATES[cls][:3] for cls in ("bicycle", "motorcycle")}

_FIXED = {
    "tyre": TYRE,
    "glass": GLASS,
    "dark": (45, 45, 50),
    "orange": (20, 110, 245),
    "white": (240, 240, 240),
    "red": (30, 30, 210),
}


def part_colours(cls: str, style: int, slots: list[str]) -> np.ndarray:
    """BGR colour per part, chosen by the instance's style seed (stable across frames)."""
    rng = np.random.default_rng(int(style))
    palette = {
        "paint": (
            BUS_PAINT
            if cls == "bus"
            else [(30, 190, 235)]
            if cls == "construction_vehicle"
            else CAR_PAINT
        ),
        "cargo": CARGO,
        "shirt": SHIRT,
        "pants": PANTS,
        "skin": SKIN,
    }
    chosen = {k: v[int(rng.integers(len(v)))] for k, v in palette.items()}
    out = [chosen.get(slot, _FIXED.get(slot, BLACK)) for slot in slots]
    return np.asarray(out, dtype=np.float64)


def parts_for(cls: str, riderless: bool) -> list[Part]:
    return RIDERLESS[cls] if riderless and cls in RIDERLESS else TEMPLATES[cls]


def template_corners(parts: list[Part]) -> np.ndarray:
    """Unit corners (P, 8, 3) of parts, in box fractions, same order as geometry.box_corners."""
    out = np.zeros((len(parts), 8, 3))
    for i, (x0, x1, y0, y1, z0, z1, sb, st, _) in enumerate(parts):
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        hx, hy = (x1 - x0) / 2, (y1 - y0) / 2
        for k, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
            out[i, k] = (cx + sx * hx * sb, cy + sy * hy * sb, z0)
            out[i, k + 4] = (cx + sx * hx * st, cy + sy * hy * st, z1)
    return out
