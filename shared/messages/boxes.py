"""Boxes on the wire: :class:`~lasp.shared.boxes.Boxes` as a map of arrays, and its checks.

Detections and Stream messages carry their boxes this way; the client checks the
boxes a plugin returns with the same rules (:func:`check_boxes`), so a bad box is
caught where it is made, not at the receiver.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..boxes import Boxes
from ..classes import ATTRIBUTES, DETECTION_CLASSES
from .fields import F8, I8, check_array, check_finite, fail

MAX_BOXES = 100_000

_BOX_SHAPES: dict[str, tuple[int | None, ...]] = {
    "center": (None, 3), "size": (None, 3), "yaw": (None,), "velocity": (None, 2),
    "label": (None,), "score": (None,), "attribute": (None,),
}


def boxes_to_wire(boxes: Boxes) -> dict[str, Any]:
    """The arrays of ``boxes`` as a map (float64/int64, contiguous; copies only if needed)."""
    out: dict[str, Any] = {}
    for name in _BOX_SHAPES:
        dt = np.int64 if name in ("label", "attribute") else np.float64
        out[name] = np.ascontiguousarray(getattr(boxes, name), dtype=dt)
    if boxes.traj is not None:
        out["traj"] = np.ascontiguousarray(boxes.traj, dtype=np.float64)
        out["traj_prob"] = np.ascontiguousarray(boxes.traj_prob, dtype=np.float64)
        out["traj_times"] = np.ascontiguousarray(boxes.traj_times, dtype=np.float64)
    if boxes.extra:
        out["extra"] = dict(boxes.extra)
    return out


def boxes_from_wire(d: Any, where: str = "boxes", *, check: bool = True) -> Boxes:
    """Validate a wire map and build :class:`Boxes` from it (arrays stay views).

    ``check=False`` skips the value checks (types and shapes are always checked),
    for callers that run :func:`check_boxes` themselves.
    """
    if not isinstance(d, Mapping):
        raise fail(where, f"expected map, got {type(d).__name__}")
    arrs = {}
    for name, shape in _BOX_SHAPES.items():
        if name not in d:
            raise fail(where, f"missing field {name!r}")
        dt = I8 if name in ("label", "attribute") else F8
        arrs[name] = check_array(f"{where}.{name}", d[name], dt, shape)
    traj_ndim = {"traj": 4, "traj_prob": 2, "traj_times": 1}
    if any(d.get(k) is not None for k in traj_ndim):
        for k, nd in traj_ndim.items():
            arrs[k] = check_array(f"{where}.{k}", d.get(k), F8, (None,) * nd)
    extra = d.get("extra", {})
    if not isinstance(extra, Mapping) or not all(isinstance(k, str) for k in extra):
        raise fail(f"{where}.extra", "expected a map with str keys")
    try:
        boxes = Boxes(**arrs, extra=dict(extra))
    except ValueError as exc:
        raise fail(where, str(exc)) from None
    if check:
        check_boxes(boxes, where)
    return boxes


def check_boxes(b: Boxes, where: str = "boxes") -> None:
    """Sane values: finite geometry, scores in [0, 1], known classes and attributes."""
    with np.errstate(all="ignore"):  # inf - inf in a sum is the very thing we detect
        _check_boxes(b, where)


def _check_boxes(b: Boxes, where: str) -> None:
    if len(b) > MAX_BOXES:
        raise fail(where, f"{len(b)} boxes, at most {MAX_BOXES}")
    if not len(b):
        return
    for name in ("center", "size", "yaw", "score"):
        check_finite(f"{where}.{name}", getattr(b, name))
    if np.isinf(b.velocity).any():  # nuScenes leaves some velocities NaN; inf is wrong
        raise fail(f"{where}.velocity", "contains inf")
    if b.size.min() < 0:
        raise fail(f"{where}.size", "negative box size")
    if b.score.min() < 0 or b.score.max() > 1:
        raise fail(f"{where}.score", "outside [0, 1]")
    if b.label.min() < 0 or b.label.max() >= len(DETECTION_CLASSES):
        raise fail(f"{where}.label", f"outside [0, {len(DETECTION_CLASSES)})")
    if b.attribute.min() < -1 or b.attribute.max() >= len(ATTRIBUTES):
        raise fail(f"{where}.attribute", f"outside [-1, {len(ATTRIBUTES)})")
    if b.traj is not None:
        for name in ("traj", "traj_prob", "traj_times"):
            check_finite(f"{where}.{name}", getattr(b, name))
        prob = b.traj_prob
        if prob.size and (prob.min() < 0 or np.abs(prob.sum(axis=1) - 1.0).max() > 1e-3):
            raise fail(f"{where}.traj_prob", "not probabilities summing to 1 per box")
        if len(b.traj_times) > 1 and (b.traj_times[1:] <= b.traj_times[:-1]).any():
            raise fail(f"{where}.traj_times", "not strictly increasing")


def boxes_from_wire_unchecked(d: Any, where: str) -> Boxes:
    return boxes_from_wire(d, where, check=False)  # __post_init__ checks values once


def checked_boxes(where: str, v: Any) -> Boxes:
    if not isinstance(v, Boxes):
        raise fail(where, f"expected Boxes, got {type(v).__name__}")
    check_boxes(v, where)
    return v
