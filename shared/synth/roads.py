"""A procedural road network: a jittered grid of intersections joined by curved roads.

Roads are two-way with two lanes each way, so agents can follow lanes, change
lanes and turn at intersections. The network also paints the ground texture
(asphalt, lane markings, sidewalks, grass) the cameras see.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .paths import Path, hermite, offset_polyline

LANE_WIDTH = 3.5
LANES_PER_DIRECTION = 2
CARRIAGEWAY_HALF = LANE_WIDTH * LANES_PER_DIRECTION  # centre line to outer lane edge
SHOULDER = 2.5  # parking strip beyond the outer lane
SIDEWALK = 3.0
INTERSECTION_RADIUS = 13.0  # roads are trimmed this far from a node; turns live inside
MAP_RESOLUTION = 0.125  # metres per ground-texture pixel
MAP_MARGIN = 70.0


@dataclass(frozen=True)
class Road:
    """An undirected road between nodes a and b, with its centre line from a to b."""

    a: int
    b: int
    centre: Path  # trimmed at both intersections

    def reference(self, forward: bool) -> Path:
        """Travel reference line for one direction: between that direction's two lanes."""
        pts = self.centre.points if forward else self.centre.points[::-1]
        return Path.from_points(offset_polyline(pts, -LANE_WIDTH))


@dataclass
class RoadNetwork:
    nodes: np.ndarray  # (V, 2)
    roads: list[Road]
    neighbours: dict[int, list[tuple[int, int]]]  # node -> [(road index, other node)]

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        pts = np.concatenate([r.centre.points for r in self.roads] + [self.nodes])
        lo = pts.min(axis=0) - MAP_MARGIN
        hi = pts.max(axis=0) + MAP_MARGIN
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    def directed_reference(self, road: int, from_node: int) -> Path:
        r = self.roads[road]
        return r.reference(forward=(r.a == from_node))


def generate_network(rng: np.random.Generator, nx: int = 4, ny: int = 4) -> RoadNetwork:
    """Nodes on a jittered grid; each grid edge becomes a curved road, a few are dropped."""
    spacing = rng.uniform(80.0, 100.0)
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    nodes = np.stack([gx.ravel(), gy.ravel()], axis=1) * spacing
    nodes = nodes + rng.uniform(-12.0, 12.0, size=nodes.shape)
    index = {
        (int(i), int(j)): k for k, (i, j) in enumerate(zip(gx.ravel(), gy.ravel(), strict=True))
    }
    edges = []
    for (i, j), k in index.items():
        if (i + 1, j) in index:
            edges.append((k, index[(i + 1, j)]))
        if (i, j + 1) in index:
            edges.append((k, index[(i, j + 1)]))
    # Drop some edges (T-junctions, irregular blocks) while every node keeps >= 2 roads.
    degree = np.zeros(len(nodes), dtype=int)
    for a, b in edges:
        degree[a] += 1
        degree[b] += 1
    kept = []
    for e in rng.permutation(len(edges)):
        a, b = edges[e]
        if rng.random() < 0.15 and degree[a] > 2 and degree[b] > 2:
            degree[a] -= 1
            degree[b] -= 1
            continue
        kept.append(edges[e])
    roads = []
    neighbours: dict[int, list[tuple[int, int]]] = {k: [] for k in range(len(nodes))}
    for a, b in sorted(kept):
        roads.append(Road(a, b, _curved_centre(rng, nodes[a], nodes[b])))
        neighbours[a].append((len(roads) - 1, b))
        neighbours[b].append((len(roads) - 1, a))
    return RoadNetwork(nodes=nodes, roads=roads, neighbours=neighbours)


def _curved_centre(rng: np.random.Generator, pa: np.ndarray, pb: np.ndarray) -> Path:
    """A Hermite curve from pa to pb whose end tangents are tilted, then trimmed at both ends."""
    d = pb - pa
    length = float(np.linalg.norm(d))
    base = np.arctan2(d[1], d[0])
    ta, tb = base + rng.uniform(-0.35, 0.35, size=2)
    # A mid-road bend now and then, so curvature changes along a road.
    if rng.random() < 0.5:
        mid = (pa + pb) / 2 + np.array([-d[1], d[0]]) / length * rng.uniform(-20, 20)
        first = hermite(pa, _tan(ta, length / 2), mid, _tan(base, length / 2), 120)
        second = hermite(mid, _tan(base, length / 2), pb, _tan(tb, length / 2), 120)
        pts = np.concatenate([first, second[1:]])
    else:
        pts = hermite(pa, _tan(ta, length), pb, _tan(tb, length), 240)
    full = Path.from_points(pts)
    r = INTERSECTION_RADIUS
    keep = (full.s >= r) & (full.s <= full.length - r)
    return Path.from_points(full.points[keep])


def _tan(angle: float, scale: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle)]) * scale


def turn_connector(a: Path, b: Path) -> np.ndarray:
    """A smooth curve from the end of path a to the start of path b (through an intersection)."""
    pa, ha = a.sample(np.array(a.length))
    pb, hb = b.sample(np.array(0.0))
    dist = float(np.linalg.norm(pb - pa))
    scale = max(dist, 1.0) * 1.1
    return hermite(pa, _tan(float(ha), scale), pb, _tan(float(hb), scale), 40)


def build_route(
    rng: np.random.Generator, net: RoadNetwork, road: int, from_node: int, min_length: float
) -> tuple[Path, np.ndarray]:
    """A random drive from a road: straight on is likelier than a turn, never a U-turn.

    Returns the route and the arc lengths at which it enters each intersection.
    """
    pieces: list[np.ndarray] = []
    prev = net.directed_reference(road, from_node)
    pieces.append(prev.points)
    total = prev.length
    node = net.roads[road].b if net.roads[road].a == from_node else net.roads[road].a
    junctions = []
    while total < min_length:
        junctions.append(total)
        heading_in = _end_heading(prev)
        options = [(r, n) for r, n in net.neighbours[node] if r != road]
        if not options:
            options = net.neighbours[node]
        nxt = [net.directed_reference(r, node) for r, _ in options]
        turn = np.array(
            [abs((_start_heading(p) - heading_in + np.pi) % (2 * np.pi) - np.pi) for p in nxt]
        )
        weight = np.where(turn < 0.5, 2.0, 1.0)
        k = int(rng.choice(len(options), p=weight / weight.sum()))
        conn = turn_connector(prev, nxt[k])
        pieces.append(conn[1:])
        pieces.append(nxt[k].points[1:])
        total += float(np.linalg.norm(np.diff(conn, axis=0), axis=1).sum()) + nxt[k].length
        road, node, prev = options[k][0], options[k][1], nxt[k]
    return Path.from_points(np.concatenate(pieces)), np.array(junctions)


def _start_heading(p: Path) -> float:
    return float(p.sample(np.array(0.0))[1])


def _end_heading(p: Path) -> float:
    return float(p.sample(np.array(p.length))[1])


# ----------------------------------------------------------------------------- ground texture
GRASS = (70, 120, 85)  # BGR
ASPHALT = (88, 88, 92)
SIDEWALK_COLOUR = (165, 170, 172)
WHITE = (235, 235, 235)
YELLOW = (40, 200, 230)


@dataclass(frozen=True)
class GroundMap:
    """The ground texture in global coordinates: col = (x - x0)/res, row = (y - y0)/res."""

    image: np.ndarray  # (H, W, 3) uint8 BGR
    x0: float
    y0: float
    resolution: float

    def map_from_ground(self) -> np.ndarray:
        """3x3 matrix taking ground (x, y, 1) to map pixel (col, row, 1)."""
        r = self.resolution
        return np.array([[1 / r, 0, -self.x0 / r], [0, 1 / r, -self.y0 / r], [0, 0, 1.0]])


def paint_ground(
    rng: np.random.Generator, net: RoadNetwork, res: float = MAP_RESOLUTION
) -> GroundMap:
    """Grass with noise, sidewalks, asphalt, lane markings and crosswalks, drawn with OpenCV."""
    x0, y0, x1, y1 = net.bounds
    w, h = int(np.ceil((x1 - x0) / res)), int(np.ceil((y1 - y0) / res))
    img = np.empty((h, w, 3), np.uint8)
    img[:] = GRASS

    def px(points: np.ndarray) -> np.ndarray:
        return np.round(
            np.stack([(points[:, 0] - x0) / res, (points[:, 1] - y0) / res], 1) * 16
        ).astype(np.int32)

    def stroke(points: np.ndarray, colour, width_m: float) -> None:
        cv2.polylines(
            img, [px(points)], False, colour, max(1, round(width_m / res)), cv2.LINE_AA, 4
        )

    half_paved = CARRIAGEWAY_HALF + SHOULDER
    for road in net.roads:  # sidewalks first, asphalt over their inner part
        stroke(road.centre.points, SIDEWALK_COLOUR, 2 * (half_paved + SIDEWALK))
    for k, node in enumerate(net.nodes):
        if net.neighbours[k]:
            cv2.circle(
                img,
                tuple(px(node[None])[0]),
                round((INTERSECTION_RADIUS + half_paved + SIDEWALK) / res * 16),
                SIDEWALK_COLOUR,
                -1,
                cv2.LINE_AA,
                4,
            )
    for road in net.roads:
        stroke(_extended(road.centre, INTERSECTION_RADIUS).points, ASPHALT, 2 * half_paved)
    for k, node in enumerate(net.nodes):
        if net.neighbours[k]:
            cv2.circle(
                img,
                tuple(px(node[None])[0]),
                round((INTERSECTION_RADIUS + 4) / res * 16),
                ASPHALT,
                -1,
                cv2.LINE_AA,
                4,
            )
    for road in net.roads:
        pts = road.centre.points
        stroke(offset_polyline(pts, 0.18), YELLOW, 0.14)
        stroke(offset_polyline(pts, -0.18), YELLOW, 0.14)
        stroke(offset_polyline(pts, CARRIAGEWAY_HALF), WHITE, 0.18)
        stroke(offset_polyline(pts, -CARRIAGEWAY_HALF), WHITE, 0.18)
        for side in (-1.0, 1.0):
            lane_line = Path.from_points(offset_polyline(pts, side * LANE_WIDTH))
            for seg in _dashes(lane_line, on=3.0, off=6.0):
                stroke(seg, WHITE, 0.15)
        for end in (0.0, road.centre.length):  # crosswalk stripes across each road end
            p, hd = road.centre.sample(np.array(end))
            direction = np.array([np.cos(hd), np.sin(hd)])
            normal = np.array([-direction[1], direction[0]])
            inward = 1.0 if end == 0.0 else -1.0
            centre = p + direction * inward * 2.0
            for off in np.arange(-CARRIAGEWAY_HALF + 0.5, CARRIAGEWAY_HALF, 1.2):
                a = centre + normal * off - direction * 1.5
                b = centre + normal * off + direction * 1.5
                stroke(np.stack([a, b]), WHITE, 0.5)
    return GroundMap(image=_add_texture(rng, img), x0=x0, y0=y0, resolution=res)


def _add_texture(rng: np.random.Generator, img: np.ndarray) -> np.ndarray:
    """Large blotches and fine grain, so the ground visibly moves under ego motion."""
    h, w = img.shape[:2]
    blotch = rng.standard_normal((h // 64 + 2, w // 64 + 2), dtype=np.float32)
    blotch = cv2.resize(blotch, (w, h), interpolation=cv2.INTER_CUBIC)
    grain = rng.standard_normal((h // 2 + 1, w // 2 + 1), dtype=np.float32)
    grain = cv2.resize(grain, (w, h), interpolation=cv2.INTER_NEAREST)
    noise = cv2.addWeighted(blotch, 10.0, grain, 7.0, 0.0).astype(np.int16)
    out = img.astype(np.int16)
    out += noise[..., None]
    return np.clip(out, 0, 255, out=out).astype(np.uint8)


def _extended(path: Path, by: float) -> Path:
    p0, h0 = path.sample(np.array(0.0))
    p1, h1 = path.sample(np.array(path.length))
    a = p0 - by * np.array([np.cos(h0), np.sin(h0)])
    b = p1 + by * np.array([np.cos(h1), np.sin(h1)])
    return Path.from_points(np.concatenate([a[None], path.points, b[None]]))


def _dashes(path: Path, on: float, off: float) -> list[np.ndarray]:
    starts = np.arange(0.0, path.length - on, on + off)
    return [path.sample(np.linspace(s, s + on, 4))[0] for s in starts]
