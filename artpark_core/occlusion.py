"""Which beacons another module's body hides from a camera (DESIGN.md §4, "Occlusion").

The camera sits at P, the front axle midpoint — the point the bearing model
(:mod:`artpark_core.sensing`, paper §5) measures from, so the sight lines tested here are the
ones whose angles the camera reports. A beacon is **hidden** when its line of sight, the
segment camera → beacon, runs through an occluder: some point of the segment lies deeper than
``tol`` inside one of the occluding bodies. The bodies are the rectangles of
:func:`artpark_core.contact.boxes` (two per module); which modules occlude is the caller's
choice (the world side: every module but the observer itself and the leader whose beacons it
looks at — the beacons sit on the leader's own rear face). The tolerance makes touching not
crossing, as for contact (:data:`artpark_core.contact.TOUCH`): a sight line that grazes a corner
or runs along an edge, or a beacon sitting on a body's outline, is not hidden.

The test is Liang–Barsky clipping of the segment by each convex outline, vectorised over
beacons × occluders × edges: the segment X(t) = camera + t·(beacon − camera), t ∈ [0, 1], is
inside edge e's half-plane (shrunk by ``tol``) where n_e·(X(t) − c_e) < −tol, n_e the unit
outward normal at corner c_e; each edge bounds t from one side, and the sight line crosses the
body iff the bounds leave an open interval.

Shapes: camera (2,); beacons (M, 2) (three for a module's A, B, C); occluders (K, 4, 2),
convex quadrilaterals, either orientation; result (M,) bool.
"""

from __future__ import annotations

import numpy as np

from artpark_core.contact import TOUCH


def _outward_normals(occluders: np.ndarray) -> np.ndarray:
    """Unit outward edge normals (K, 4, 2) of convex quadrilaterals (K, 4, 2); edge e runs from
    corner e to corner e + 1 (cyclically), whatever the corners' orientation."""
    edge = np.roll(occluders, -1, axis=1) - occluders
    n = np.stack([edge[..., 1], -edge[..., 0]], axis=-1)  # outward for counter-clockwise
    x, y = occluders[..., 0], occluders[..., 1]
    area2 = np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1)  # (K,)
    n = n * np.where(area2 < 0, -1.0, 1.0)[:, None, None]
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def hidden_beacons(camera: np.ndarray, beacons: np.ndarray, occluders: np.ndarray,
                   tol: float = TOUCH) -> np.ndarray:
    """Which beacons (M, 2) a camera at ``camera`` (2,) cannot see past ``occluders`` (K, 4, 2):
    (M,) bool, True where the segment camera → beacon runs deeper than ``tol`` [m] inside some
    occluder (module docstring). No occluders (K = 0): nothing is hidden."""
    a = np.asarray(camera, dtype=float)
    b = np.asarray(beacons, dtype=float)
    r = np.asarray(occluders, dtype=float)
    if a.shape != (2,):
        raise ValueError(f"occlusion.hidden_beacons: camera must have shape (2,), got {a.shape}")
    if b.ndim != 2 or b.shape[1] != 2:
        raise ValueError(f"occlusion.hidden_beacons: beacons must have shape (M, 2), "
                         f"got {b.shape}")
    if r.ndim != 3 or r.shape[1:] != (4, 2):
        raise ValueError(f"occlusion.hidden_beacons: occluders must have shape (K, 4, 2), "
                         f"got {r.shape}")
    if not tol >= 0:
        raise ValueError(f"occlusion.hidden_beacons: tol must be >= 0, got {tol}")
    if r.shape[0] == 0:
        return np.zeros(b.shape[0], dtype=bool)
    n = _outward_normals(r)  # (K, 4, 2)
    start = np.einsum("ked,ked->ke", n, a - r)  # n·(camera − c): (K, 4)
    rate = np.einsum("ked,md->mke", n, b - a)  # n·(beacon − camera): (M, K, 4)
    room = -tol - start[None]  # inside the shrunk half-plane ⇔ t·rate < room
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # ±inf compare right
        ratio = room / rate
    lo = np.where(rate < 0, ratio, -np.inf).max(axis=-1)  # (M, K)
    hi = np.where(rate > 0, ratio, np.inf).min(axis=-1)
    parallel_inside = np.where(rate == 0, room > 0, True).all(axis=-1)
    crosses = (np.maximum(lo, 0.0) < np.minimum(hi, 1.0)) & parallel_inside
    return crosses.any(axis=-1)


def near_sight_lines(camera: np.ndarray, beacons: np.ndarray, centres: np.ndarray,
                     radii: np.ndarray) -> np.ndarray:
    """Which discs (``centres`` (K, 2), ``radii`` (K,)) come within their radius of some sight
    line camera (2,) → beacon (``beacons`` (M, 2)): (K,) bool. An occluder held in a disc that
    is False cannot hide any of these beacons (its outline keeps away from every segment), so
    :func:`hidden_beacons` may leave it out: a broad phase before the exact test."""
    a = np.asarray(camera, dtype=float)
    d = np.asarray(beacons, dtype=float) - a  # (M, 2)
    w = np.asarray(centres, dtype=float).reshape(-1, 2) - a  # (K, 2)
    dd = np.einsum("md,md->m", d, d)  # (M,)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(np.where(dd > 0, (w @ d.T) / dd, 0.0), 0.0, 1.0)  # (K, M)
    gap = w[:, None, :] - t[..., None] * d[None]  # centre − nearest point of each segment
    r = np.asarray(radii, dtype=float).reshape(-1)
    return (np.einsum("kmd,kmd->km", gap, gap) <= (r * r)[:, None]).any(axis=1)
