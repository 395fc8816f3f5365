"""Boxes from whatever a detector has at hand: :class:`Boxes`, or a plain dict of arrays.

`DetectorClient.send` (lasp/client.py) goes through :func:`as_boxes`, so a program
that never heard of this project's `Boxes` can answer with the arrays it already
has. Everything is checked here, in the caller's process and with the caller's
names, because a malformed message would only be dropped by every receiver with a
log line in *their* logs — far from the bug.

A dict holds one entry per quantity, N boxes each, in the global frame:

=============  ========  =====================================================
key            shape     meaning
=============  ========  =====================================================
center         (N, 3)    x, y, z in metres
size           (N, 3)    width, length, height in metres
yaw            (N,)      heading in radians
score          (N,)      confidence in [0, 1]
label / name   (N,)      class: indices into DETECTION_CLASSES, or class names
velocity       (N, 2)    vx, vy in m/s (optional, default 0: standing still)
attribute      (N,)      indices into ATTRIBUTES or names, -1 none (optional)
traj           (N,M,S,2) future global x, y per mode (optional, with the next two)
traj_prob      (N, M)    mode probabilities, rows summing to 1
traj_times     (S,)      seconds after the frame's data time
=============  ========  =====================================================

Anything array-like (lists, numpy arrays, CPU torch tensors) is accepted and cast
to float64/int64; an empty detection is fine (`N = 0`, empty lists allowed).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from lasp.shared.boxes import Boxes
from lasp.shared.classes import ATTRIBUTE_INDEX, CLASS_INDEX, DETECTION_CLASSES
from lasp.shared.messages import MessageError
from lasp.shared.messages.boxes import check_boxes

__all__ = ["BoxesError", "as_boxes"]

# key -> the shape after N (None: the trajectory's free sizes)
_FLOATS: dict[str, tuple[int | None, ...]] = {
    "center": (3,), "size": (3,), "yaw": (), "score": (), "velocity": (2,),
}
_TRAJ = ("traj", "traj_prob", "traj_times")
_KEYS = (*_FLOATS, "label", "name", "attribute", *_TRAJ)


class BoxesError(ValueError):
    """Boxes given to the client are malformed; the message names the key and the fix."""


def as_boxes(boxes: Boxes | Mapping[str, Any]) -> Boxes:
    """Checked :class:`Boxes` from `Boxes` or a dict of arrays (see the module docstring).

    Raises BoxesError on a missing or unknown key, a wrong shape, a class name that
    is not a detection class, or values a receiver would reject (NaN, score > 1, ...).
    """
    if isinstance(boxes, Boxes):
        out = boxes
    elif isinstance(boxes, Mapping):
        out = _from_dict(boxes)
    else:
        raise BoxesError(f"boxes must be lasp.shared.boxes.Boxes or a dict of arrays, got "
                         f"{type(boxes).__name__}")
    try:
        check_boxes(out)
    except MessageError as exc:
        raise BoxesError(str(exc)) from None
    return out


def _from_dict(d: Mapping[str, Any]) -> Boxes:
    unknown = sorted(str(k) for k in d if k not in _KEYS)
    if unknown:
        raise BoxesError(f"boxes: unknown key(s) {unknown}; the keys are {', '.join(_KEYS)}")
    missing = [k for k in ("center", "size", "yaw", "score") if k not in d]
    if "label" not in d and "name" not in d:
        missing.append("label (or name)")
    if missing:
        raise BoxesError(f"boxes: missing {', '.join(missing)}")
    if "label" in d and "name" in d:
        raise BoxesError("boxes: give the class once, as label or as name, not both")
    center = _floats(d, "center", None)
    n = len(center)
    arrays = {k: _floats(d, k, n) for k in ("size", "yaw", "score")}
    arrays["velocity"] = (_floats(d, "velocity", n) if d.get("velocity") is not None
                          else np.zeros((n, 2)))
    cls_key = "label" if "label" in d else "name"
    arrays["label"] = _indices(d[cls_key], cls_key, n, CLASS_INDEX, "detection class")
    arrays["attribute"] = (_indices(d["attribute"], "attribute", n, ATTRIBUTE_INDEX, "attribute")
                           if d.get("attribute") is not None else np.full(n, -1, np.int64))
    traj = _trajectories(d, n)
    try:
        return Boxes(center=center, **arrays, **traj)
    except ValueError as exc:  # the trajectories disagree among themselves
        raise BoxesError(str(exc)) from None


def _array(d: Mapping[str, Any], key: str, dtype: type) -> np.ndarray:
    try:
        return np.asarray(d[key], dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise BoxesError(f"boxes[{key!r}] is not numeric: {exc}") from None


def _floats(d: Mapping[str, Any], key: str, n: int | None) -> np.ndarray:
    """A float64 array of shape (n, *tail); n None: take N from this array (center)."""
    tail = _FLOATS[key]
    arr = _array(d, key, np.float64)
    if arr.size == 0 and (n in (None, 0)):
        return arr.reshape(0, *tail)
    rows = len(arr) if arr.ndim else -1
    if arr.shape[1:] != tail or (n is not None and rows != n):
        want = ", ".join(["N", *map(str, tail)]) if tail else "N,"
        of_n = "" if n is None else f" with N = {n} boxes (the length of center)"
        raise BoxesError(f"boxes[{key!r}] has shape {arr.shape}; expected ({want}){of_n}"
                         + (" — one value per box" if not tail else ""))
    return arr


def _indices(v: Any, key: str, n: int, index: dict[str, int], what: str) -> np.ndarray:
    """Class or attribute indices from integers or names (names must be known)."""
    arr = np.asarray(v)
    if arr.size == 0 and n == 0:
        return np.zeros(0, np.int64)
    if arr.shape != (n,):
        raise BoxesError(f"boxes[{key!r}] has shape {arr.shape}; expected (N,) with N = {n} "
                         "boxes (the length of center)")
    if arr.dtype.kind in "US" or arr.dtype == object:
        names = [str(x) for x in arr]
        bad = sorted({x for x in names if x not in index})
        if bad:
            known = DETECTION_CLASSES if index is CLASS_INDEX else tuple(index)
            raise BoxesError(f"boxes[{key!r}]: {bad} not a {what}; known: {', '.join(known)}")
        return np.array([index[x] for x in names], np.int64)
    if arr.dtype.kind not in "iu":
        raise BoxesError(f"boxes[{key!r}] must be {what} indices (integers) or names, got "
                         f"dtype {arr.dtype}")
    return arr.astype(np.int64)


def _trajectories(d: Mapping[str, Any], n: int) -> dict[str, np.ndarray]:
    given = [k for k in _TRAJ if d.get(k) is not None]
    if not given:
        return {}
    if len(given) != len(_TRAJ):
        raise BoxesError(f"boxes: trajectories need all of {', '.join(_TRAJ)} "
                         f"(given: {', '.join(given)})")
    out = {k: _array(d, k, np.float64) for k in _TRAJ}
    for k, nd in zip(_TRAJ, (4, 2, 1), strict=True):
        if out[k].ndim != nd:
            raise BoxesError(f"boxes[{k!r}] has {out[k].ndim} dimensions, expected {nd} "
                             f"({_TRAJ_SHAPES[k]})")
    if len(out["traj"]) != n:
        raise BoxesError(f"boxes['traj'] has {len(out['traj'])} rows; expected N = {n} boxes")
    return out


_TRAJ_SHAPES = {"traj": "N, modes, steps, 2", "traj_prob": "N, modes", "traj_times": "steps"}
