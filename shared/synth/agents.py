"""Agents of the synthetic world and the traffic simulation that moves them.

Vehicles and cyclists follow lanes with the Intelligent Driver Model (so they
brake for leaders, pedestrians and stop lines, and accelerate again), change
lanes, slow down in curves and turn at intersections; trailers are towed along
their truck's path; pedestrians walk sidewalks, cross roads, pause and wander;
parked vehicles, cones and barriers stand still. The result is per-frame state
arrays; every step is vectorised over agents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import minimum_filter1d

from ..classes import ATTRIBUTE_INDEX
from .paths import Path
from .roads import (
    CARRIAGEWAY_HALF,
    LANE_WIDTH,
    SHOULDER,
    SIDEWALK,
    RoadNetwork,
    build_route,
)

# Mean nuScenes box sizes (w, l, h) and a relative spread per class.
CLASS_SIZE: dict[str, tuple[tuple[float, float, float], float]] = {
    "car": ((1.95, 4.6, 1.7), 0.08),
    "truck": ((2.5, 6.9, 2.9), 0.12),
    "bus": ((2.95, 11.0, 3.4), 0.05),
    "trailer": ((2.9, 10.5, 3.6), 0.1),
    "construction_vehicle": ((2.8, 6.4, 3.2), 0.1),
    "pedestrian": ((0.67, 0.73, 1.76), 0.07),
    "motorcycle": ((0.77, 2.1, 1.47), 0.06),
    "bicycle": ((0.6, 1.75, 1.3), 0.05),
    "traffic_cone": ((0.41, 0.41, 1.0), 0.08),
    "barrier": ((2.5, 0.5, 0.98), 0.05),
}
DESIRED_SPEED = {  # m/s range when driving freely
    "car": (8.0, 14.0),
    "truck": (7.0, 11.0),
    "bus": (6.0, 10.0),
    "motorcycle": (9.0, 15.0),
    "bicycle": (3.0, 6.0),
    "construction_vehicle": (2.0, 4.0),
}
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


@dataclass
class _Mover:
    cls: str
    size: np.ndarray
    path: Path
    s0: float
    v0: float
    v_des: float
    lateral0: float = 0.0
    lane_changes: tuple[tuple[float, float, float], ...] = ()  # (s start, delta, length)
    stops: tuple[tuple[float, float], ...] = ()  # (s, wait seconds)
    pauses: tuple[tuple[float, float], ...] = ()  # (t start, duration) for walkers
    pace: tuple[tuple[float, float], ...] = ()  # (t, factor): the driver's mood changes its speed
    driver: bool = True  # IDM driver (else a walker)
    towed_by: int = -1  # index of the truck towing this trailer
    tow_gap: float = 0.0


@dataclass
class _Static:
    cls: str
    size: np.ndarray
    xy: np.ndarray
    yaw: float
    attribute: int


def sample_size(rng: np.random.Generator, cls: str) -> np.ndarray:
    mean, spread = CLASS_SIZE[cls]
    return np.asarray(mean) * np.clip(1 + rng.normal(0, spread, 3), 0.7, 1.3)


def _road_point(net: RoadNetwork, road: int, s: float, lateral: float) -> tuple[np.ndarray, float]:
    return _path_point(net.roads[road].centre, s, lateral)


class WorldPopulation:
    """Spawns the agents of one scene; deterministic for a generator state."""

    def __init__(self, rng: np.random.Generator, net: RoadNetwork, duration: float) -> None:
        self.rng, self.net, self.duration = rng, net, duration
        self.movers: list[_Mover] = []
        self.statics: list[_Static] = []
        self.occupied: list[np.ndarray] = []
        self.road_weight = np.full(len(net.roads), 1.0 / len(net.roads))
        self.ego = self._spawn_ego()
        # Spawn where the ego will be: roads weighted by closeness to its drive.
        drive = self.ego.path.sample(np.arange(self.ego.s0, self.ego.s0 + 14 * duration, 5.0))[0]
        mids = np.array([r.centre.sample(np.array(r.centre.length / 2))[0] for r in net.roads])
        d = np.linalg.norm(mids[:, None] - drive[None], axis=-1).min(axis=1)
        w = np.exp(-d / 45.0) + 0.02
        self.road_weight = w / w.sum()

    def _pick_road(self) -> int:
        return int(self.rng.choice(len(self.net.roads), p=self.road_weight))

    # -- helpers
    def _free(self, xy: np.ndarray, radius: float) -> bool:
        if not self.occupied:
            return True
        occ = np.asarray(self.occupied)
        return bool(np.all(np.linalg.norm(occ - xy, axis=1) > radius))

    def _random_route(
        self, min_length: float, road: int | None = None, from_node: int | None = None
    ) -> tuple[Path, np.ndarray]:
        rng, net = self.rng, self.net
        if road is None:
            road = self._pick_road()
            from_node = net.roads[road].a if rng.random() < 0.5 else net.roads[road].b
        return build_route(rng, net, road, from_node, min_length)

    def _junction_stops(
        self, junctions: np.ndarray, prob: float
    ) -> tuple[tuple[float, float], ...]:
        keep = self.rng.random(len(junctions)) < prob
        waits = self.rng.uniform(0.8, 3.0, len(junctions))
        return tuple(
            (float(j) - 2.0, float(w)) for j, w, k in zip(junctions, waits, keep, strict=True) if k
        )

    def _lane_changes(
        self, s0: float, lateral0: float, length: float
    ) -> tuple[tuple[float, float, float], ...]:
        if self.rng.random() > 0.6:
            return ()
        start = s0 + self.rng.uniform(10.0, 120.0)
        if start + 60 > length:
            return ()
        delta = -2 * lateral0  # to the other lane of the same direction
        out = [(start, delta, self.rng.uniform(18.0, 35.0))]
        if self.rng.random() < 0.3:
            out.append((start + self.rng.uniform(50, 110), -delta, self.rng.uniform(18.0, 35.0)))
        return tuple(out)

    def _pace(self) -> tuple[tuple[float, float], ...]:
        """A few moments where the desired speed changes: accelerating and braking phases."""
        k = int(self.rng.integers(2, 7))
        times = np.sort(self.rng.uniform(0, self.duration, k))
        return tuple((float(t), float(self.rng.uniform(0.3, 1.2))) for t in times)

    # -- spawners
    def _spawn_ego(self) -> _Mover:
        rng = self.rng
        length = 16.0 * self.duration + 80
        path, junctions = self._random_route(length)
        lateral0 = float(rng.choice([-LANE_WIDTH / 2, LANE_WIDTH / 2]))
        s0 = 5.0
        ego = _Mover(
            "car",
            np.array([1.9, 4.5, 1.6]),
            path,
            s0,
            rng.uniform(4, 9),
            rng.uniform(9.0, 12.5),
            lateral0,
            self._lane_changes(s0, lateral0, path.length),
            self._junction_stops(junctions, 0.45),
            pace=self._pace(),
        )
        self.ego_route_start = path.points[0]
        self.ego_junctions = junctions
        self.occupied.append(path.sample(np.array(s0))[0])
        return ego

    def spawn_driver(self, cls: str, on_ego_road: bool = False) -> None:
        rng = self.rng
        length = 16.0 * self.duration + 100
        for _ in range(12):
            if on_ego_road:
                path, junctions = build_route(rng, self.net, *self._ego_first_road(), length)
                s0 = self.ego.s0 + rng.uniform(14.0, 90.0) * rng.choice([1, 1, 1, -1])
                s0 = max(s0, 3.0)
            else:
                path, junctions = self._random_route(length)
                s0 = rng.uniform(0, max(1.0, path.length * 0.25))
            if cls == "bicycle":
                lateral0 = -LANE_WIDTH / 2 - 1.1
            else:
                lateral0 = float(rng.choice([-LANE_WIDTH / 2, LANE_WIDTH / 2]))
            xy = path.sample(np.array(s0))[0]
            if not self._free(xy, 9.0):
                continue
            size = sample_size(rng, cls)
            lo, hi = DESIRED_SPEED[cls]
            v_des = rng.uniform(lo, hi)
            lc = () if cls in ("bicycle", "bus") else self._lane_changes(s0, lateral0, path.length)
            mover = _Mover(
                cls,
                size,
                path,
                s0,
                v_des * rng.uniform(0.3, 1.0),
                v_des,
                lateral0,
                lc,
                self._junction_stops(junctions, 0.3 if cls != "bus" else 0.6),
                pace=self._pace(),
            )
            self.movers.append(mover)
            self.occupied.append(xy)
            if cls == "truck" and rng.random() < 0.3 and s0 > 25:
                trailer_size = sample_size(rng, "trailer")
                gap = size[1] / 2 + 1.2 + trailer_size[1] / 2
                self.movers.append(
                    _Mover(
                        "trailer",
                        trailer_size,
                        path,
                        s0 - gap,
                        0,
                        0,
                        lateral0,
                        lc,
                        towed_by=len(self.movers) - 1,
                        tow_gap=gap,
                    )
                )
                self.occupied.append(path.sample(np.array(s0 - gap))[0])
            return

    def _ego_first_road(self) -> tuple[int, int]:
        # The ego route starts on a directed road; find which by its first point.
        for k, road in enumerate(self.net.roads):
            for node in (road.a, road.b):
                ref = self.net.directed_reference(k, node)
                if np.allclose(ref.points[0], self.ego_route_start):
                    return k, node
        raise RuntimeError("ego route does not start on a road")

    def spawn_walker(self, wander: bool = False) -> None:
        rng, net = self.rng, self.net
        road = self._pick_road()
        centre = net.roads[road].centre
        side = float(rng.choice([-1.0, 1.0]))
        walk = CARRIAGEWAY_HALF + SHOULDER + SIDEWALK / 2
        s = rng.uniform(0, centre.length)
        if wander:  # open ground beside the road: heading random walk
            start, h = _road_point(net, road, s, side * (walk + rng.uniform(6, 20)))
            heading = h + rng.uniform(-np.pi, np.pi)
            pts = [start]
            for _ in range(14):
                heading += rng.normal(0, 0.9)
                pts.append(
                    pts[-1] + rng.uniform(2.5, 5.0) * np.array([np.cos(heading), np.sin(heading)])
                )
            waypoints = np.asarray(pts)
        else:
            pts = [_road_point(net, road, s, side * walk)[0]]
            lateral = side * walk
            for _ in range(4):
                s = float(np.clip(s + rng.uniform(6, 30) * rng.choice([-1, 1]), 0, centre.length))
                pts.append(_road_point(net, road, s, lateral)[0])
                if rng.random() < 0.5:  # cross the road, straight or a little diagonal
                    lateral = -lateral
                    s = float(np.clip(s + rng.uniform(-4, 4), 0, centre.length))
                    pts.append(_road_point(net, road, s, lateral)[0])
            waypoints = _weave(rng, np.asarray(pts))
        path = Path.from_points(_chaikin(waypoints, 3))
        if path.length < 2 or not self._free(path.points[0], 1.2):
            return
        v = rng.uniform(0.9, 1.7)
        pauses = tuple(
            (float(rng.uniform(0, self.duration)), float(rng.uniform(1.0, 3.0)))
            for _ in range(int(rng.integers(0, 4)))
        )
        self.movers.append(
            _Mover(
                "pedestrian",
                sample_size(rng, "pedestrian"),
                path,
                0.0,
                v,
                v,
                pauses=pauses,
                driver=False,
                pace=self._pace(),
            )
        )
        self.occupied.append(path.points[0])

    def spawn_parked(self, cls: str) -> None:
        rng, net = self.rng, self.net
        for _ in range(12):
            road = self._pick_road()
            centre = net.roads[road].centre
            side = float(rng.choice([-1.0, 1.0]))
            s = rng.uniform(4, max(5.0, centre.length - 4))
            lateral = CARRIAGEWAY_HALF + SHOULDER / 2 + 0.2
            if cls in ("bicycle", "motorcycle"):
                lateral = CARRIAGEWAY_HALF + SHOULDER + 0.6
            xy, h = _road_point(net, road, s, side * lateral)
            size = sample_size(rng, cls)
            if not self._free(xy, max(size[1], 2.0) * 0.75 + 3.0):
                continue
            yaw = h if side < 0 else h + np.pi  # parked along the direction of travel
            attr = "cycle.without_rider" if cls in ("bicycle", "motorcycle") else "vehicle.parked"
            self.statics.append(_Static(cls, size, xy, float(yaw), ATTRIBUTE_INDEX[attr]))
            self.occupied.append(xy)
            return

    def spawn_idle_pedestrian(self, sitting: bool) -> None:
        rng, net = self.rng, self.net
        road = self._pick_road()
        side = float(rng.choice([-1.0, 1.0]))
        s = rng.uniform(0, net.roads[road].centre.length)
        xy, h = _road_point(
            net, road, s, side * (CARRIAGEWAY_HALF + SHOULDER + rng.uniform(0.5, SIDEWALK))
        )
        size = sample_size(rng, "pedestrian")
        if sitting:
            size[2] *= 0.7
        attr = "pedestrian.sitting_lying_down" if sitting else "pedestrian.standing"
        self.statics.append(
            _Static(
                "pedestrian", size, xy, float(h + rng.uniform(-np.pi, np.pi)), ATTRIBUTE_INDEX[attr]
            )
        )
        self.occupied.append(xy)

    def spawn_work_zone(self, cls: str, on_ego_route: bool = False) -> None:
        """Cones or barriers in a line on a road's shoulder, often with a construction vehicle.

        `on_ego_route` puts the zone beside the ego's own lane ahead of it (away from
        intersections), so every scene has such objects within their evaluation range.
        """
        rng, net = self.rng, self.net
        count = int(rng.integers(5, 11) if cls == "traffic_cone" else rng.integers(3, 7))
        spacing = rng.uniform(2.0, 3.5) if cls == "traffic_cone" else rng.uniform(2.6, 3.0)
        if on_ego_route:
            path = self.ego.path
            start = self._clear_stretch(count * spacing)
            if start is None:
                return
            shoulder = -(LANE_WIDTH + SHOULDER * 0.45)  # the reference runs between the lanes
            beyond = -(LANE_WIDTH + SHOULDER + SIDEWALK + 4.0)
        else:
            road = self._pick_road()
            path = net.roads[road].centre
            start = rng.uniform(2, max(3.0, path.length - count * spacing - 2))
            side = float(rng.choice([-1.0, 1.0]))
            shoulder = side * (CARRIAGEWAY_HALF + SHOULDER * 0.45)
            beyond = side * (CARRIAGEWAY_HALF + SHOULDER + SIDEWALK + 4.0)
        for k in range(count):
            xy, h = _path_point(path, start + k * spacing, shoulder)
            if not self._free(xy, 1.0):
                continue
            size = sample_size(rng, cls)
            yaw = h + np.pi / 2 if cls == "barrier" else rng.uniform(-np.pi, np.pi)
            self.statics.append(_Static(cls, size, xy, float(yaw), -1))
            self.occupied.append(xy)
        if rng.random() < 0.7:
            xy, h = _path_point(path, start + count * spacing / 2, beyond)
            if self._free(xy, 4.0):
                parked = rng.random() < 0.5
                attr = ATTRIBUTE_INDEX["vehicle.parked" if parked else "vehicle.stopped"]
                size = sample_size(rng, "construction_vehicle")
                yaw = float(h + rng.uniform(-0.5, 0.5))
                self.statics.append(_Static("construction_vehicle", size, xy, yaw, attr))
                self.occupied.append(xy)

    def spawn_parked_on_ego_route(self, cls: str) -> None:
        """A parked vehicle on the shoulder of the ego's road ahead."""
        size = sample_size(self.rng, cls)
        for _ in range(10):
            s = self._clear_stretch(size[1])
            if s is None:
                return
            xy, h = _path_point(self.ego.path, s, -(LANE_WIDTH + SHOULDER / 2 + 0.3))
            if self._free(xy, size[1] / 2 + 1.5):
                self.statics.append(_Static(cls, size, xy, h, ATTRIBUTE_INDEX["vehicle.parked"]))
                self.occupied.append(xy)
                return

    def _clear_stretch(self, length: float) -> float | None:
        """An arc length on the ego's route ahead with `length` m clear of intersections."""
        ego = self.ego
        for _ in range(30):
            s = ego.s0 + self.rng.uniform(20.0, max(25.0, 5.0 * self.duration))
            clash = (self.ego_junctions > s - 35.0) & (self.ego_junctions < s + length + 8.0)
            if not clash.any() and s + length < ego.path.length:
                return s
        return None


def _path_point(path: Path, s: float, lateral: float) -> tuple[np.ndarray, float]:
    p, h = path.sample(np.array(s))
    return p + lateral * np.array([-np.sin(h), np.cos(h)]), float(h)


def _weave(
    rng: np.random.Generator, points: np.ndarray, step: float = 3.5, sigma: float = 0.4
) -> np.ndarray:
    """Waypoints every `step` m with sideways jitter: people weave around each other and
    obstacles instead of walking ruler-straight."""
    path = Path.from_points(points)
    s = np.append(np.arange(0.0, path.length, step), path.length)
    xy, h = path.sample(s)
    off = rng.normal(0.0, sigma, len(s))
    off[[0, -1]] = 0.0
    return xy + off[:, None] * np.stack([-np.sin(h), np.cos(h)], axis=1)


def _chaikin(points: np.ndarray, iterations: int) -> np.ndarray:
    """Corner cutting, so walkers turn smoothly instead of snapping heading."""
    for _ in range(iterations):
        a, b = points[:-1], points[1:]
        q = 0.75 * a + 0.25 * b
        r = 0.25 * a + 0.75 * b
        points = np.concatenate([points[:1], np.stack([q, r], 1).reshape(-1, 2), points[-1:]])
    return points


def populate(rng: np.random.Generator, net: RoadNetwork, duration: float) -> WorldPopulation:
    """The scene's cast, in nuScenes-like proportions."""
    pop = WorldPopulation(rng, net, duration)
    # Every class should meet the ego in a scene: a few agents start on its own road.
    near_ego = {"car": 5, "truck": 2, "bus": 1, "bicycle": 1, "motorcycle": 1}
    for cls, n in near_ego.items():
        for _ in range(n):
            pop.spawn_driver(cls, on_ego_road=True)
    mix = {
        "car": 0.70,
        "truck": 0.10,
        "bus": 0.05,
        "motorcycle": 0.07,
        "bicycle": 0.06,
        "construction_vehicle": 0.02,
    }
    classes = list(mix)
    for cls in rng.choice(classes, size=40, p=np.array(list(mix.values()))):
        pop.spawn_driver(str(cls))
    parked = {"car": 0.72, "truck": 0.08, "trailer": 0.06, "bicycle": 0.08, "motorcycle": 0.06}
    for cls in rng.choice(list(parked), size=36, p=np.array(list(parked.values()))):
        pop.spawn_parked(str(cls))
    for k in range(48):
        pop.spawn_walker(wander=k % 3 == 0)
    for k in range(12):
        pop.spawn_idle_pedestrian(sitting=k % 3 == 0)
    pop.spawn_work_zone("traffic_cone", on_ego_route=True)
    pop.spawn_work_zone("barrier", on_ego_route=True)
    pop.spawn_parked_on_ego_route("trailer")
    for cls in ("traffic_cone", "barrier"):
        pop.spawn_work_zone(cls)
    return pop


# ----------------------------------------------------------------------------- simulation
def _smoothstep(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smooth 0->1 ramp and its derivative."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u), 6 * u * (1 - u)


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
            limit = minimum_filter1d(limit, size=ahead, origin=-(ahead // 2), mode="nearest")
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


def _mover_attributes(movers: list[_Mover], speed: np.ndarray) -> np.ndarray:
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
