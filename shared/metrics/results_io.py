"""Read and write nuScenes detection-results JSON as per-sample `Boxes`.

Format (the devkit's): `{"results": {sample_token: [box, ...]}, "meta": {...}}`
with each box `{sample_token, translation[3], size[3] (w, l, h), rotation[4]
(w, x, y, z), velocity[2], detection_name, detection_score, attribute_name}`.
GT files may omit `detection_score` (read as 1.0) and may carry `num_pts` (lidar +
radar points, -1 unknown) and `ego_translation` (box centre minus ego position),
which drive the devkit's filters. Bad input raises `ResultsFormatError` naming the
file, the sample and the box, never a deep traceback.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..boxes import Boxes
from ..classes import ATTRIBUTE_INDEX, ATTRIBUTES, CLASS_INDEX, DETECTION_CLASSES
from ..geometry import quat_to_yaw, yaw_to_quat

_VECTORS = {"translation": 3, "size": 3, "rotation": 4, "velocity": 2}
_OPTIONAL_VECTORS = {"ego_translation": 3}


class ResultsFormatError(ValueError):
    """A results file that is not valid nuScenes detection-results JSON."""


@dataclass
class DetectionResults:
    """One results file: sample tokens in file order and their boxes."""

    path: str
    tokens: list[str]
    boxes: list[Boxes]
    num_pts: list[np.ndarray]  # per sample (N,), -1 where not given
    ego_dist: list[np.ndarray]  # per sample (N,), BEV norm of ego_translation, 0 if not given
    meta: dict = field(default_factory=dict)

    def index(self) -> dict[str, int]:
        return {t: i for i, t in enumerate(self.tokens)}

    @property
    def num_boxes(self) -> int:
        return sum(len(b) for b in self.boxes)


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _box_problem(box: Any, token: str, require_score: bool) -> str | None:
    """What is wrong with one box record, or None (the slow, precise check)."""
    if not isinstance(box, dict):
        return f"must be an object, got {type(box).__name__}"
    required = [*_VECTORS, "detection_name"] + (["detection_score"] if require_score else [])
    missing = [k for k in required if k not in box]
    if missing:
        return f"missing key(s) {missing}"
    for key, n in {**_VECTORS, **{k: v for k, v in _OPTIONAL_VECTORS.items() if k in box}}.items():
        v = box[key]
        if not isinstance(v, list) or len(v) != n or not all(_is_number(x) for x in v):
            return f"'{key}' must be a list of {n} numbers, got {v!r}"
        if key != "velocity" and not all(math.isfinite(x) for x in v):
            return f"'{key}' must be finite, got {v!r}"
    if any(x <= 0 for x in box["size"]):
        return f"'size' must be positive, got {box['size']!r}"
    if not any(box["rotation"]):
        return "'rotation' is a zero quaternion"
    if box["detection_name"] not in CLASS_INDEX:
        return (f"unknown detection_name {box['detection_name']!r} "
                f"(expected one of {', '.join(DETECTION_CLASSES)})")
    if "detection_score" in box and (
        not _is_number(box["detection_score"]) or not math.isfinite(box["detection_score"])
    ):
        return f"'detection_score' must be a finite number, got {box['detection_score']!r}"
    attr = box.get("attribute_name", "")
    if attr != "" and attr not in ATTRIBUTE_INDEX:
        return f"unknown attribute_name {attr!r} (expected '' or one of {', '.join(ATTRIBUTES)})"
    pts = box.get("num_pts", -1)
    if not isinstance(pts, int) or isinstance(pts, bool):
        return f"'num_pts' must be an integer, got {box['num_pts']!r}"
    if "sample_token" in box and box["sample_token"] != token:
        return f"sample_token {box['sample_token']!r} differs from its key"
    return None


def _columns(
    records: list, owners: list[str], require_score: bool
) -> dict[str, np.ndarray] | None:
    """All boxes as arrays in one pass per field; None if anything is off (checked slowly then)."""
    n = len(records)
    try:
        cols = {k: np.array([r[k] for r in records]) for k in _VECTORS}
        cols["label"] = np.array([CLASS_INDEX[r["detection_name"]] for r in records], np.int64)
        cols["attribute"] = np.array(
            [ATTRIBUTE_INDEX[a] if a else -1
             for a in (r.get("attribute_name", "") for r in records)],
            dtype=np.int64,
        )
        if require_score:
            cols["score"] = np.array([r["detection_score"] for r in records])
        else:
            cols["score"] = np.array([r.get("detection_score", 1.0) for r in records])
        cols["num_pts"] = np.array([r.get("num_pts", -1) for r in records])
        cols["ego"] = np.array([r.get("ego_translation", (0.0, 0.0, 0.0)) for r in records])
        if not all(r.get("sample_token", t) == t for r, t in zip(records, owners, strict=True)):
            return None
    except (KeyError, TypeError, ValueError, AttributeError):
        return None
    shapes = {**_VECTORS, "ego": 3}
    if any(cols[k].shape != (n, d) or cols[k].dtype.kind not in "fiu" for k, d in shapes.items()):
        return None
    if cols["score"].shape != (n,) or cols["score"].dtype.kind not in "fiu":
        return None
    if cols["num_pts"].shape != (n,) or cols["num_pts"].dtype.kind not in "iu":
        return None
    finite = ("translation", "size", "rotation", "ego", "score")
    if not all(np.isfinite(cols[k]).all() for k in finite):
        return None
    if not (cols["size"] > 0).all() or not np.abs(cols["rotation"]).sum(1).all():
        return None
    return cols


def _first_problem(results: dict, require_score: bool) -> str:
    for token, records in results.items():
        for i, r in enumerate(records):
            problem = _box_problem(r, token, require_score)
            if problem:
                return f"sample {token!r}, box {i}: {problem}"
    return "malformed boxes"


def parse_results(
    content: Any, path: str = "<memory>", require_score: bool = True
) -> DetectionResults:
    """Parse an already-loaded results document (see the module doc for the format)."""
    if not isinstance(content, dict) or "results" not in content:
        raise ResultsFormatError(f"{path}: no top-level 'results' object")
    results = content["results"]
    if not isinstance(results, dict):
        raise ResultsFormatError(f"{path}: 'results' must map sample tokens to lists of boxes")
    meta = content.get("meta") or {}
    if not isinstance(meta, dict):
        raise ResultsFormatError(f"{path}: 'meta' must be an object")
    tokens = list(results)
    for token, records in results.items():
        if not isinstance(records, list):
            raise ResultsFormatError(f"{path}: sample {token!r}: expected a list of boxes")
    counts = [len(results[t]) for t in tokens]
    records = [r for t in tokens for r in results[t]]
    owners = [t for t, c in zip(tokens, counts, strict=True) for _ in range(c)]
    cols = _columns(records, owners, require_score) if records else None
    if records and cols is None:
        raise ResultsFormatError(f"{path}: {_first_problem(results, require_score)}")
    if not records:
        empty = [Boxes.empty() for _ in tokens]
        return DetectionResults(path, tokens, empty, [np.zeros(0, np.int64) for _ in tokens],
                                [np.zeros(0) for _ in tokens], meta)
    f64 = {k: cols[k].astype(np.float64) for k in (*_VECTORS, "score", "ego")}
    yaw = quat_to_yaw(f64["rotation"])
    ego_dist = np.sqrt(np.sum(f64["ego"][:, :2] ** 2, axis=1))
    cuts = np.cumsum(counts)[:-1]

    def split(a: np.ndarray) -> list[np.ndarray]:
        return np.split(a, cuts)

    parts = zip(split(f64["translation"]), split(f64["size"]), split(yaw),
                split(f64["velocity"]), split(cols["label"]), split(f64["score"]),
                split(cols["attribute"]), strict=True)
    boxes = [Boxes(center=c, size=z, yaw=y, velocity=v, label=lb, score=sc, attribute=at)
             for c, z, y, v, lb, sc, at in parts]
    return DetectionResults(path, tokens, boxes, split(cols["num_pts"].astype(np.int64)),
                            split(ego_dist), meta)


def load_results(path: str | Path, *, require_score: bool = True) -> DetectionResults:
    """Read a results file; `require_score=False` for GT files (missing scores read as 1)."""
    p = str(path)
    try:
        with open(p, encoding="utf-8") as f:
            content = json.load(f)
    except OSError as e:
        raise ResultsFormatError(f"{p}: cannot read ({e.strerror or e})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ResultsFormatError(f"{p}: not valid JSON ({e})") from None
    return parse_results(content, p, require_score)


def boxes_to_records(
    token: str, boxes: Boxes, *, num_pts: np.ndarray | None = None, with_score: bool = True
) -> list[dict]:
    """JSON records of one sample's boxes (rotation from yaw about +z)."""
    quats = yaw_to_quat(boxes.yaw)
    out = []
    for i in range(len(boxes)):
        rec = {
            "sample_token": token,
            "translation": boxes.center[i].tolist(),
            "size": boxes.size[i].tolist(),
            "rotation": quats[i].tolist(),
            "velocity": boxes.velocity[i].tolist(),
            "detection_name": DETECTION_CLASSES[int(boxes.label[i])],
            "attribute_name": ATTRIBUTES[a] if (a := int(boxes.attribute[i])) >= 0 else "",
        }
        if with_score:
            rec["detection_score"] = float(boxes.score[i])
        if num_pts is not None:
            rec["num_pts"] = int(num_pts[i])
        out.append(rec)
    return out


def results_document(
    tokens: Sequence[str], boxes: Sequence[Boxes], meta: dict | None = None, *,
    num_pts: Sequence[np.ndarray] | None = None, with_score: bool = True,
) -> dict:
    """The results document of per-sample boxes."""
    if len(tokens) != len(boxes):
        raise ValueError("one token per sample")
    results = {
        t: boxes_to_records(t, b, num_pts=None if num_pts is None else num_pts[i],
                            with_score=with_score)
        for i, (t, b) in enumerate(zip(tokens, boxes, strict=True))
    }
    default_meta = {"use_camera": True, "use_lidar": False, "use_radar": False,
                    "use_map": False, "use_external": False}
    return {"results": results, "meta": {**default_meta, **(meta or {})}}


def write_results(
    path: str | Path, tokens: Sequence[str], boxes: Sequence[Boxes], meta: dict | None = None, *,
    num_pts: Sequence[np.ndarray] | None = None, with_score: bool = True,
) -> None:
    """Write per-sample boxes as a results file (GT: `with_score=False`, optional num_pts)."""
    doc = results_document(tokens, boxes, meta, num_pts=num_pts, with_score=with_score)
    with open(path, "w", encoding="utf-8") as f:
        json.dump(doc, f)
