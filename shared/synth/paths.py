"""Arc-length parametrised 2D polylines: the lanes and routes agents drive along."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Path:
    """A dense polyline with cumulative arc length, sampled by distance travelled."""

    points: np.ndarray  # (P, 2)
    s: np.ndarray  # (P,) cumulative length, s[0] = 0

    @classmethod
    def from_points(cls, points: np.ndarray) -> Path:
        points = np.asarray(points, dtype=np.float64)
        keep = np.ones(len(points), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6
        points = points[keep]
        seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
        return cls(points=points, s=np.concatenate([[0.0], np.cumsum(seg)]))

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def sample(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (..., 2) and headings (...) at arc lengths s (clamped to the path)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 2)
        seg = self.s[i + 1] - self.s[i]
        u = (s - self.s[i]) / np.where(seg > 0, seg, 1.0)
        a, b = self.points[i], self.points[i + 1]
        pos = a + (b - a) * u[..., None]
        d = b - a
        return pos, np.arctan2(d[..., 1], d[..., 0])

    def curvature(self, s: np.ndarray, ds: float = 2.0) -> np.ndarray:
        """Unsigned curvature (1/m) from the heading change over +-ds."""
        _, h0 = self.sample(np.asarray(s) - ds)
        _, h1 = self.sample(np.asarray(s) + ds)
        dh = np.abs((h1 - h0 + np.pi) % (2 * np.pi) - np.pi)
        return dh / (2 * ds)


def hermite(p0: np.ndarray, t0: np.ndarray, p1: np.ndarray, t1: np.ndarray, n: int) -> np.ndarray:
    """Cubic Hermite curve from p0 (tangent t0) to p1 (tangent t1), n points."""
    u = np.linspace(0.0, 1.0, n)[:, None]
    h00 = 2 * u**3 - 3 * u**2 + 1
    h10 = u**3 - 2 * u**2 + u
    h01 = -2 * u**3 + 3 * u**2
    h11 = u**3 - u**2
    return h00 * p0 + h10 * t0 + h01 * p1 + h11 * t1


def offset_polyline(points: np.ndarray, offset: float | np.ndarray) -> np.ndarray:
    """Points shifted to the left of the travel direction by `offset` metres."""
    d = np.gradient(points, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1)
    return points + normal * np.asarray(offset, dtype=np.float64).reshape(-1, 1)
