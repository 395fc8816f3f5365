"""Every annotated instance as a time-sorted track: exact boxes, interpolation, velocity, futures.

All annotations live in flat arrays sorted by (instance, time), so looking up a
box at any time for many instances is one searchsorted, not a loop over boxes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..classes import ATTRIBUTE_INDEX, CLASS_INDEX, category_to_class
from ..geometry import quat_to_yaw, slerp
from .tables import Tables

_SHIFT = 45  # bits for time within a key: 2**45 us is about 400 days


@dataclass
class TrackTable:
    """Flat per-annotation arrays, sorted by (instance, timestamp)."""

    instance: np.ndarray  # (A,) int64 index into instance_tokens
    timestamp: np.ndarray  # (A,) int64 us (of the annotation's sample)
    key_index: np.ndarray  # (A,) int64 position of the sample in its scene's sample chain
    translation: np.ndarray  # (A, 3)
    rotation: np.ndarray  # (A, 4) quaternions
    size: np.ndarray  # (A, 3)
    label: np.ndarray  # (A,) class index, -1 for categories outside the detection classes
    attribute: np.ndarray  # (A,) index or -1
    visibility: np.ndarray  # (A,) int 1..4, 0 unknown
    num_pts: np.ndarray  # (A,) lidar + radar points
    velocity: np.ndarray  # (A, 2) as the devkit's box_velocity, NaN where undefined
    sample_index: np.ndarray  # (A,) index into the sample table
    instance_tokens: list[str]
    annotation_tokens: list[str]
    t_min: int

    def keys(self, instance: np.ndarray, t: np.ndarray) -> np.ndarray:
        return (np.asarray(instance, np.int64) << _SHIFT) | (np.asarray(t, np.int64) - self.t_min)

    @property
    def sorted_keys(self) -> np.ndarray:
        return self.keys(self.instance, self.timestamp)

    def at_sample(self, sample_index: int) -> np.ndarray:
        """Indices of the annotations of one sample."""
        return np.flatnonzero(self.sample_index == sample_index)

    def interpolate(self, instance: np.ndarray, t: np.ndarray) -> dict[str, np.ndarray]:
        """Boxes of instances at times t, between their two bracketing annotations.

        `valid` is False where an instance is not annotated on both sides of t in consecutive
        samples (it appeared or vanished there). Translation is linear, rotation slerped.
        """
        instance = np.asarray(instance, np.int64)
        t = np.asarray(t, np.int64)
        keys = self.sorted_keys
        q = self.keys(instance, t)
        k = np.searchsorted(keys, q, side="right") - 1
        k = np.clip(k, 0, len(keys) - 1)
        k1 = np.minimum(k + 1, len(keys) - 1)
        exact = (self.instance[k] == instance) & (self.timestamp[k] == t)
        bracket = (
            (self.instance[k] == instance)
            & (self.instance[k1] == instance)
            & (self.timestamp[k] <= t)
            & (self.timestamp[k1] > t)
            & (self.key_index[k1] == self.key_index[k] + 1)
        )
        valid = exact | bracket
        span = np.maximum(self.timestamp[k1] - self.timestamp[k], 1)
        u = np.where(exact, 0.0, np.clip((t - self.timestamp[k]) / span, 0.0, 1.0))
        translation = (
            self.translation[k] + (self.translation[k1] - self.translation[k]) * u[:, None]
        )
        rotation = slerp(self.rotation[k], self.rotation[k1], u)
        nearest = np.where(u < 0.5, k, k1)
        velocity = self.velocity[k] + (self.velocity[k1] - self.velocity[k]) * u[:, None]
        return {
            "valid": valid,
            "translation": translation,
            "rotation": rotation,
            "yaw": quat_to_yaw(rotation),
            "size": self.size[k],
            "label": self.label[k],
            "attribute": self.attribute[nearest],
            "visibility": self.visibility[nearest],
            "num_pts": self.num_pts[nearest],
            "velocity": np.where(exact[:, None], self.velocity[k], velocity),
        }

    def future(
        self, instance: np.ndarray, t0: np.ndarray, step_times: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Future xy (N, S, 2) of instances at t0 + step_times (seconds), and a validity mask.

        A step is valid where the instance is annotated on both sides of that time.
        """
        instance = np.asarray(instance, np.int64)
        n, s = len(instance), len(step_times)
        times = (
            np.asarray(t0, np.int64).reshape(-1, 1)
            + np.round(np.asarray(step_times) * 1e6).astype(np.int64)[None]
        )
        res = self.interpolate(np.repeat(instance, s), np.broadcast_to(times, (n, s)).ravel())
        return res["translation"][:, :2].reshape(n, s, 2), res["valid"].reshape(n, s)


def build_tracks(tables: Tables, sample_position: dict[str, int]) -> TrackTable:
    """Vectorised arrays of every sample_annotation, with the devkit's velocity rule."""
    anns = tables.rows["sample_annotation"]
    inst_tokens = [r["token"] for r in tables.rows["instance"]]
    cat_name = {c["token"]: c["name"] for c in tables.rows["category"]}
    inst_label = np.array(
        [_label(cat_name.get(r["category_token"], "")) for r in tables.rows["instance"]], np.int64
    )
    attr_name = {a["token"]: a["name"] for a in tables.rows["attribute"]}
    sample_idx = tables.index["sample"]
    samples = tables.rows["sample"]
    a = len(anns)
    inst = np.fromiter((tables.index["instance"][r["instance_token"]] for r in anns), np.int64, a)
    s_idx = np.fromiter((sample_idx[r["sample_token"]] for r in anns), np.int64, a)
    ts = np.array([samples[i]["timestamp"] for i in s_idx], np.int64).reshape(a)
    key_pos = np.fromiter((sample_position[r["sample_token"]] for r in anns), np.int64, a)
    trans = np.array([r["translation"] for r in anns], np.float64).reshape(a, 3)
    rot = np.array([r["rotation"] for r in anns], np.float64).reshape(a, 4)
    size = np.array([r["size"] for r in anns], np.float64).reshape(a, 3)
    attr = np.array(
        [
            ATTRIBUTE_INDEX.get(attr_name.get(r["attribute_tokens"][0], ""), -1)
            if r["attribute_tokens"]
            else -1
            for r in anns
        ],
        np.int64,
    ).reshape(a)
    vis = np.array([int(r.get("visibility_token") or 0) for r in anns], np.int64).reshape(a)
    pts = np.array(
        [int(r.get("num_lidar_pts", 1)) + int(r.get("num_radar_pts", 0)) for r in anns], np.int64
    ).reshape(a)
    t_min = int(ts.min()) if a else 0
    order = np.lexsort((ts, inst))
    tokens = [anns[i]["token"] for i in order]
    inst, s_idx, ts, key_pos = inst[order], s_idx[order], ts[order], key_pos[order]
    trans, rot, size, attr, vis, pts = (
        trans[order],
        rot[order],
        size[order],
        attr[order],
        vis[order],
        pts[order],
    )
    velocity = _devkit_velocity(inst, ts, trans, anns, order)
    return TrackTable(
        inst,
        ts,
        key_pos,
        trans,
        rot,
        size,
        inst_label[inst] if a else inst,
        attr,
        vis,
        pts,
        velocity,
        s_idx,
        inst_tokens,
        tokens,
        t_min,
    )


def _label(category: str) -> int:
    cls = category_to_class(category)
    return CLASS_INDEX[cls] if cls is not None else -1


def _devkit_velocity(
    inst: np.ndarray,
    ts: np.ndarray,
    trans: np.ndarray,
    anns: list[dict],
    order: np.ndarray,
    max_time_diff: float = 1.5,
) -> np.ndarray:
    """nuscenes-devkit box_velocity: difference of the prev and next annotations (or self),
    NaN if neither exists or they are too far apart in time."""
    a = len(inst)
    if a == 0:
        return np.zeros((0, 2))
    has_prev = np.array([anns[i]["prev"] != "" for i in order])
    has_next = np.array([anns[i]["next"] != "" for i in order])
    # prev/next pointers follow the instance's chain, which is its sorted neighbour here.
    idx = np.arange(a)
    first = np.where(has_prev, idx - 1, idx)
    last = np.where(has_next, idx + 1, idx)
    first = np.clip(first, 0, a - 1)
    last = np.clip(last, 0, a - 1)
    dt = (ts[last] - ts[first]) * 1e-6
    limit = np.where(has_prev & has_next, 2 * max_time_diff, max_time_diff)
    ok = (has_prev | has_next) & (dt > 0) & (dt <= limit)
    vel = (trans[last, :2] - trans[first, :2]) / np.where(ok, dt, 1.0)[:, None]
    return np.where(ok[:, None], vel, np.nan)
