"""The traffic simulation: every agent of a scene moved step by step, vectorised over agents.

Vehicles and cyclists follow lanes with the Intelligent Driver Model (so they
brake for leaders, pedestrians and stop lines, and accelerate again), change
lanes, slow down in curves and turn at intersections; trailers are towed along
their truck's path; pedestrians walk their paths, pause and stop at the end;
parked vehicles, cones and barriers stand still. The result is per-frame state
arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from ..classes import ATTRIBUTE_INDEX
from .agents import Mover
from .paths import Path
from .population import WorldPopulation

PATH_STEP = 0.25  # metres between resampled path points
LATERAL_ACCEL = 2.2  # m/s^2 a driver accepts in curves
SIM_SUBSTEPS = 4


@dataclass
class SimResult:
    """Per-frame states of all agents (N) and the ego, F frames."""

    classes: list[str]
    size: np.ndarray  # (N, 3) w, l, h
    style: np.ndarray  # (N,) uint32 seed of each agent's look
    pos: np.ndarray  # (N, F, 2)
    yaw: np.ndarray  # (N, F)
    speed: np.ndarray  # (N, F)
    attribute: np.ndarray  # (N, F) index into ATTRIBUTES, -1 for none
    ego_pos: np.ndarray  # (F, 2)
    ego_yaw: np.ndarray  # (F,)
    ego_speed: np.ndarray  # (F,)


def _smoothstep(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smooth 0->1 ramp and its derivative."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u), 6 * u * (1 - u)


def min_ahead(x: np.ndarray, n: int) -> np.ndarray:
    """out[i] = min(x[i : i + n]), the last value repeated past the end (numpy only: the
    generator also runs where scipy is not installed, see deploy/train/gpu.sh)."""
    padded = np.pad(x, (0, n - 1), mode="edge")
    return sliding_window_view(padded, n).min(axis=1)


class _PackedPaths:
    """All movers' paths resampled at PATH_STEP into one flat array, for vectorised lookup."""

    def __init__(self, paths: list[Path]) -> None:
        pts, heads, vlim, offsets, counts = [], [], [], [], []
        total = 0
        for p in paths:
            s = np.arange(0.0, p.length + PATH_STEP / 2, PATH_STEP)
            xy, h = p.sample(s)
            kappa = p.curvature(s)
            limit = np.sqrt(LATERAL_ACCEL / np.maximum(kappa, 1e-4))
            # Look ahead 35 m: a driver slows before the curve, not in it.
            ahead = int(35 / PATH_STEP)
            limit = min_ahead(limit, ahead)
            pts.append(xy)
            heads.append(np.unwrap(h))
            vlim.append(limit)
            offsets.append(total)
            counts.append(len(s))
            total += len(s)
        self.xy = np.concatenate(pts)
        self.heading = np.concatenate(heads)
        self.vlim = np.concatenate(vlim)
        self.offset = np.asarray(offsets)
        self.count = np.asarray(counts)

    def lookup(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, heading and curve speed limit of each mover at its arc length."""
        f = np.clip(s / PATH_STEP, 0, self.count - 1.001)
        i = np.floor(f).astype(np.int64)
        u = (f - i)[:, None]
        k = self.offset + i
        xy = self.xy[k] * (1 - u) + self.xy[k + 1] * u
        h = self.heading[k] * (1 - u[:, 0]) + self.heading[k + 1] * u[:, 0]
        return xy, h, self.vlim[k]


def simulate(pop: WorldPopulation, n_frames: int, fps: float) -> SimResult:
    """Integrate all movers (ego first) and sample their states at every frame."""
    movers = [pop.ego, *pop.movers]
    n = len(movers)
    paths = _PackedPaths([m.path for m in movers])
    length = np.array([m.size[1] for m in movers])
    width = np.array([m.size[0] for m in movers])
    s = np.array([m.s0 for m in movers], dtype=np.float64)
    v = np.array([m.v0 for m in movers], dtype=np.float64)
    v_des = np.array([m.v_des for m in movers])
    driver = np.array([m.driver and m.towed_by < 0 for m in movers])
    walker = np.array([not m.driver for m in movers])
    towed = np.array([m.towed_by + 1 if m.towed_by >= 0 else -1 for m in movers])  # +1: ego first
    tow_gap = np.array([m.tow_gap for m in movers])
    lateral0 = np.array([m.lateral0 for m in movers])
    lc = _pad([m.lane_changes for m in movers], 3, (np.inf, 0.0, 1.0))
    stops = _pad([m.stops for m in movers], 8, (np.inf, 0.0))
    pauses = _pad([m.pauses for m in movers], 3, (np.inf, 0.0))
    pace = _pad([m.pace for m in movers], 6, (np.inf, 1.0))
    stop_done = ~np.isfinite(stops[..., 0])
    waited = np.zeros(stops.shape[:2])

    statics = pop.statics
    st_xy = np.array([o.xy for o in statics]).reshape(-1, 2)
    st_yaw = np.array([o.yaw for o in statics])
    st_len = np.array([o.size[1] for o in statics])
    st_wid = np.array([o.size[0] for o in statics])

    dt = 1.0 / fps / SIM_SUBSTEPS
    rec_pos = np.zeros((n, n_frames, 2))
    rec_yaw = np.zeros((n, n_frames))
    rec_v = np.zeros((n, n_frames))
    for step in range(n_frames * SIM_SUBSTEPS):
        t = step * dt
        started = t >= pace[..., 0]
        last = np.where(started.any(1), started.shape[1] - 1 - np.argmax(started[:, ::-1], 1), -1)
        mood = np.where(last >= 0, pace[np.arange(n), np.maximum(last, 0), 1], 1.0)
        v_goal = v_des * mood
        s = np.where(towed >= 0, s[np.maximum(towed, 0)] - tow_gap, s)
        v = np.where(towed >= 0, v[np.maximum(towed, 0)], v)
        ramp, dramp = _smoothstep((s[:, None] - lc[..., 0]) / lc[..., 2])
        lat = lateral0 + (lc[..., 1] * ramp).sum(1)
        dlat = (lc[..., 1] * dramp / lc[..., 2]).sum(1)
        ref, head, vlim = paths.lookup(s)
        normal = np.stack([-np.sin(head), np.cos(head)], 1)
        pos = ref + normal * lat[:, None]
        yaw = head + np.arctan(dlat)
        if step % SIM_SUBSTEPS == 0:
            f = step // SIM_SUBSTEPS
            rec_pos[:, f], rec_yaw[:, f], rec_v[:, f] = pos, yaw, v
        # Leaders: anything ahead in the mover's own corridor (pedestrians and statics always).
        all_xy = np.concatenate([pos, st_xy])
        all_yaw = np.concatenate([yaw, st_yaw])
        all_len = np.concatenate([length, st_len])
        all_wid = np.concatenate([width, st_wid])
        all_v = np.concatenate([v, np.zeros(len(statics))])
        always = np.concatenate([walker, np.ones(len(statics), bool)])
        rel = all_xy[None] - pos[:, None]
        c, sn = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        fwd = rel[..., 0] * c + rel[..., 1] * sn
        side = -rel[..., 0] * sn + rel[..., 1] * c
        dcos = np.cos(all_yaw[None] - yaw[:, None])
        corridor = np.abs(side) < (width[:, None] + all_wid[None]) / 2 + 0.3
        candidate = (fwd > 0) & (fwd < 80) & corridor & ((dcos > 0.5) | always[None])
        candidate[np.arange(n), np.arange(n)] = False
        gap = np.where(candidate, fwd - (length[:, None] + all_len[None]) / 2, np.inf)
        lead = np.argmin(gap, axis=1)
        lead_gap = gap[np.arange(n), lead]
        lead_v = np.where(
            np.isfinite(lead_gap), all_v[lead] * np.maximum(dcos[np.arange(n), lead], 0), 0
        )
        # Stop lines act as standing leaders until the wait there is over.
        stop_gap = np.where(stop_done, np.inf, stops[..., 0] - s[:, None] - length[:, None] / 2)
        stop_gap = np.where(stop_gap < -2.0, np.inf, stop_gap)  # passed it
        at_stop = (stop_gap < 4.0) & (v[:, None] < 0.3)
        waited = np.where(at_stop, waited + dt, waited)
        stop_done |= waited >= stops[..., 1]
        nearest_stop = stop_gap.min(axis=1)
        use_stop = nearest_stop < lead_gap
        lead_gap = np.where(use_stop, nearest_stop, lead_gap)
        lead_v = np.where(use_stop, 0.0, lead_v)
        acc = _idm(v, np.minimum(v_goal, vlim), lead_gap, lead_v)
        # Walkers: walk at their pace except during pauses and at the end of their path.
        pausing = ((t >= pauses[..., 0]) & (t < pauses[..., 0] + pauses[..., 1])).any(1)
        end = s >= paths.count * PATH_STEP - 1.0
        target = np.where(pausing | end, 0.0, np.clip(v_goal, 0.5, 2.2))
        acc = np.where(walker, np.clip((target - v) / 0.5, -2.0, 1.5), acc)
        acc = np.where(driver | walker, acc, 0.0)
        v = np.maximum(v + acc * dt, 0.0)
        s = s + v * dt

    yaw = rec_yaw  # from the path, so it holds while an agent stands still
    classes = [m.cls for m in movers[1:]] + [o.cls for o in statics]
    f = n_frames
    attr_moving = _mover_attributes(movers[1:], rec_v[1:])
    attr_static = np.repeat(np.array([o.attribute for o in statics], np.int64).reshape(-1, 1), f, 1)
    style = pop.rng.integers(0, 2**31, len(classes), dtype=np.int64).astype(np.uint32)
    return SimResult(
        classes=classes,
        size=np.array([m.size for m in movers[1:]] + [o.size for o in statics]).reshape(-1, 3),
        style=style,
        pos=np.concatenate([rec_pos[1:], np.repeat(st_xy[:, None], f, 1)]),
        yaw=np.concatenate([yaw[1:], np.repeat(st_yaw[:, None], f, 1)]),
        speed=np.concatenate([rec_v[1:], np.zeros((len(statics), f))]),
        attribute=np.concatenate([attr_moving, attr_static]),
        ego_pos=rec_pos[0],
        ego_yaw=yaw[0],
        ego_speed=rec_v[0],
    )


def _idm(v: np.ndarray, v0: np.ndarray, gap: np.ndarray, v_lead: np.ndarray) -> np.ndarray:
    """Intelligent Driver Model acceleration (Treiber et al.)."""
    a_max, b, headway, s0 = 2.2, 3.0, 1.2, 2.5
    v0 = np.maximum(v0, 0.1)
    dv = v - v_lead
    s_star = s0 + np.maximum(0.0, v * headway + v * dv / (2 * np.sqrt(a_max * b)))
    inter = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
    return np.clip(a_max * (1 - (v / v0) ** 4 - inter), -8.0, a_max)


def _mover_attributes(movers: list[Mover], speed: np.ndarray) -> np.ndarray:
    cls = np.array([m.cls for m in movers])
    vehicle = np.isin(cls, ["car", "truck", "bus", "trailer", "construction_vehicle"])
    cycle = np.isin(cls, ["bicycle", "motorcycle"])
    ped = cls == "pedestrian"
    moving = speed > 0.5
    out = np.full(speed.shape, -1, np.int64)
    out[vehicle[:, None] & moving] = ATTRIBUTE_INDEX["vehicle.moving"]
    out[vehicle[:, None] & ~moving] = ATTRIBUTE_INDEX["vehicle.stopped"]
    out[cycle] = ATTRIBUTE_INDEX["cycle.with_rider"]
    out[ped[:, None] & (speed > 0.3)] = ATTRIBUTE_INDEX["pedestrian.moving"]
    out[ped[:, None] & (speed <= 0.3)] = ATTRIBUTE_INDEX["pedestrian.standing"]
    return out


def _pad(rows: list[tuple], k: int, fill: tuple) -> np.ndarray:
    out = np.tile(np.asarray(fill, dtype=np.float64), (len(rows), k, 1))
    for i, r in enumerate(rows):
        if r:
            out[i, : len(r)] = np.asarray(r[:k], dtype=np.float64)
    return out
