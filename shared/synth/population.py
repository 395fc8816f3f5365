"""Spawning a scene's cast: where each agent starts, the route it takes and how it behaves.

Drivers get a route through the road network, lane changes, stops at junctions
and moods that change their speed; walkers get sidewalk walks with road
crossings or wanders over open ground; parked vehicles, idle pedestrians and
work zones stand still. Spawns avoid each other and cluster around the ego's
drive, so a scene's agents meet the ego. Deterministic for a generator state.
"""

from __future__ import annotations

import numpy as np

from ..classes import ATTRIBUTE_INDEX
from .agents import DESIRED_SPEED, Mover, Static, sample_size
from .paths import Path
from .roads import (
    CARRIAGEWAY_HALF,
    LANE_WIDTH,
    SHOULDER,
    SIDEWALK,
    RoadNetwork,
    build_route,
)


def _road_point(net: RoadNetwork, road: int, s: float, lateral: float) -> tuple[np.ndarray, float]:
    return _path_point(net.roads[road].centre, s, lateral)


class WorldPopulation:
    """Spawns the agents of one scene; deterministic for a generator state."""

    def __init__(self, rng: np.random.Generator, net: RoadNetwork, duration: float) -> None:
        self.rng, self.net, self.duration = rng, net, duration
        self.movers: list[Mover] = []
        self.statics: list[Static] = []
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
    def _spawn_ego(self) -> Mover:
        rng = self.rng
        length = 16.0 * self.duration + 80
        path, junctions = self._random_route(length)
        lateral0 = float(rng.choice([-LANE_WIDTH / 2, LANE_WIDTH / 2]))
        s0 = 5.0
        ego = Mover(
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
            mover = Mover(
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
                    Mover(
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
            Mover(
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
            self.statics.append(Static(cls, size, xy, float(yaw), ATTRIBUTE_INDEX[attr]))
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
            Static(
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
            self.statics.append(Static(cls, size, xy, float(yaw), -1))
            self.occupied.append(xy)
        if rng.random() < 0.7:
            xy, h = _path_point(path, start + count * spacing / 2, beyond)
            if self._free(xy, 4.0):
                parked = rng.random() < 0.5
                attr = ATTRIBUTE_INDEX["vehicle.parked" if parked else "vehicle.stopped"]
                size = sample_size(rng, "construction_vehicle")
                yaw = float(h + rng.uniform(-0.5, 0.5))
                self.statics.append(Static("construction_vehicle", size, xy, yaw, attr))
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
                self.statics.append(Static(cls, size, xy, h, ATTRIBUTE_INDEX["vehicle.parked"]))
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
