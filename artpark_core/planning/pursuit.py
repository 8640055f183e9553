"""Following a path of waypoints: pure pursuit on a polyline (pure: numpy only).

The follower's point P at ``pose`` [x, y, ψ] is projected onto the polyline (the nearest point,
its arc length s); the goal is the point a ``lookahead`` farther along it (the path's end when
that lies beyond it), and the curvature that takes P there on a circle tangent to its heading
is κ = 2 sin α / d, α the goal's bearing from the heading and d its distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Pursuit:
    """One step of pure pursuit: the curvature to steer [1/m], the arc length of P's
    projection on the path [m], and the path's length [m]."""

    curvature: float
    s: float
    length: float

    @property
    def left(self) -> float:
        """[m] of path ahead of P's projection."""
        return self.length - self.s


def arc_lengths(points: np.ndarray) -> np.ndarray:
    """The arc length at each vertex of a polyline (K, 2) → (K,)."""
    seg = np.hypot(*np.diff(np.asarray(points, dtype=float), axis=0).T)
    return np.concatenate([[0.0], np.cumsum(seg)])


def point_at(points: np.ndarray, s_vertices: np.ndarray, s: float) -> np.ndarray:
    """The point of the polyline at arc length ``s`` (clamped to its ends)."""
    s = min(max(s, 0.0), float(s_vertices[-1]))
    j = int(np.searchsorted(s_vertices, s, side="right")) - 1
    j = min(max(j, 0), len(points) - 2)
    span = s_vertices[j + 1] - s_vertices[j]
    f = 0.0 if span <= 0 else (s - s_vertices[j]) / span
    return points[j] + f * (points[j + 1] - points[j])


def project(points: np.ndarray, s_vertices: np.ndarray, p: np.ndarray) -> float:
    """The arc length of the point of the polyline nearest to ``p`` (2,)."""
    a, b = points[:-1], points[1:]
    ab = b - a
    len2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    f = np.clip(np.einsum("ij,ij->i", p - a, ab) / len2, 0.0, 1.0)
    d = np.hypot(*(a + f[:, None] * ab - p).T)
    j = int(np.argmin(d))
    return float(s_vertices[j] + f[j] * math.sqrt(len2[j]))


def pursue(pose: np.ndarray, points: np.ndarray, lookahead: float) -> Pursuit:
    """Pure pursuit of the polyline ``points`` (K ≥ 2, 2) from ``pose`` [x, y, ψ]."""
    pts = np.asarray(points, dtype=float)
    sv = arc_lengths(pts)
    p = np.asarray(pose[:2], dtype=float)
    s = project(pts, sv, p)
    goal = point_at(pts, sv, s + lookahead)
    dx, dy = goal - p
    d = math.hypot(dx, dy)
    if d < 1e-9:
        return Pursuit(0.0, s, float(sv[-1]))
    alpha = math.atan2(dy, dx) - float(pose[2])
    return Pursuit(2.0 * math.sin(alpha) / d, s, float(sv[-1]))
