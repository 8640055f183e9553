"""Random scatters of modules: start poses drawn from a seeded Generator (pure numpy).

A scatter places ``n`` modules' P points (the front axle midpoints) uniformly in a rectangle
``width`` x ``height`` centred at the origin, headings ψ uniform on [−180°, 180°), body angle
φ = 0, by sequential rejection sampling: a candidate is kept when its P point is at least
``min_separation`` from every P point placed before it.

The separation is measured between **P points**. No two modules can touch at the start — bodies
or couplers, whatever their headings — when ``min_separation`` exceeds twice the module's
:func:`reach` (the farthest point of its outline or couplers from P: with the default robot the
rear coupler tip, 0.25 m, so 0.5 m); :func:`check_scatter` refuses anything smaller. (The
module's length tip to tip, 0.3 m, is not enough: P sits near the front, so two modules back to
back need 2 × 0.25 m.)

Whether ``n`` discs fit at all is checked first against the densest packing
(:func:`packing_limit`); sequential rejection sampling jams well below that (at about 55 % of
the area covered by discs of diameter ``min_separation``), so a scatter that passes the check
may still fail after :data:`MAX_TRIES` candidates for one module — reported as a
:class:`ScatterError` too, never a hang.
"""

from __future__ import annotations

import math

import numpy as np

from artpark_core.kinematics import body_boxes_local
from artpark_core.robot import RobotParams

MAX_TRIES = 20_000
"""Candidates drawn for one module before the scatter gives up."""
BATCH = 256
"""Candidates drawn at once (the result depends on it only through the Generator's stream)."""
HEX_DENSITY = math.pi / (2 * math.sqrt(3))
"""The densest packing of equal discs in the plane (hexagonal), ≈ 0.9069."""


class ScatterError(ValueError):
    """A scatter that cannot be placed; ``field`` names the parameter at fault (``n`` or
    ``min_separation``), the message says why, on one line."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name
        self.message = message


def reach(params: RobotParams) -> float:
    """The farthest point of a straight module (φ = 0) from its P point [m]: the corners of its
    two body boxes and its two coupler tips. With φ ≠ 0 the rear body swings about the joint and
    stays within l1 + (l2 + max(overhang, rear_coupler)) of P, which this also covers."""
    front, rear = body_boxes_local(params)
    rear_in_front = rear - np.array([params.l1 + params.l2, 0.0])  # R is l1 + l2 behind P
    pts = np.vstack([front, rear_in_front,
                     [[params.front_coupler, 0.0], [-(params.l1 + params.l2 +
                                                     params.rear_coupler), 0.0]]])
    straight = float(np.max(np.hypot(pts[:, 0], pts[:, 1])))
    # any φ: the rear part lies within its own radius about J, J is l1 behind P
    rear_about_joint = float(np.max(np.hypot(rear[:, 0] - params.l2, rear[:, 1])))
    rear_about_joint = max(rear_about_joint, params.l2 + params.rear_coupler)
    return max(straight, params.l1 + rear_about_joint)


def packing_limit(width: float, height: float, min_separation: float) -> int:
    """An upper bound on how many points fit in ``width`` x ``height`` with pairwise distances
    of at least ``min_separation``: discs of that diameter about them lie in the rectangle grown
    by half of it on every side and cover at most the hexagonal density of it."""
    d = min_separation
    return int(math.floor(HEX_DENSITY * (width + d) * (height + d) / (math.pi * d * d / 4)))


def check_scatter(n: int, width: float, height: float, min_separation: float,
                  params: RobotParams) -> None:
    """ScatterError unless the scatter is possible on paper: ``min_separation`` keeps modules
    apart (> 2 :func:`reach`) and ``n`` fits under :func:`packing_limit`."""
    floor = 2 * reach(params)
    if not min_separation > floor:
        raise ScatterError("min_separation", f"{min_separation:g} m must exceed {floor:g} m (twice "
                           f"the farthest point of a module from P, {floor / 2:g} m), or two "
                           "modules could overlap at the start")
    most = packing_limit(width, height, min_separation)
    if n > most:
        raise ScatterError("n", f"{n} modules cannot be placed {min_separation:g} m apart in "
                           f"{width:g} x {height:g} m (at most {most} fit even packed densely); "
                           "give a larger area, a smaller min_separation or fewer modules")


def scatter_poses(n: int, width: float, height: float, min_separation: float,
                  rng: np.random.Generator, params: RobotParams) -> np.ndarray:
    """``n`` start poses (n, 3) [x, y, ψ] (ψ in radians, [−π, π)), drawn from ``rng`` as the
    module docstring says; ScatterError when they cannot be placed (:func:`check_scatter`, or a
    module not placed after :data:`MAX_TRIES` candidates)."""
    check_scatter(n, width, height, min_separation, params)
    lo = np.array([-width / 2, -height / 2])
    hi = np.array([width / 2, height / 2])
    placed = np.empty((n, 2))
    d2 = min_separation * min_separation
    for k in range(n):
        tries = 0
        while True:
            if tries >= MAX_TRIES:
                raise ScatterError(
                    "n", f"could not place module {k + 1} of {n} {min_separation:g} m from the "
                    f"others in {width:g} x {height:g} m after {MAX_TRIES:,} random tries; give a "
                    "larger area, a smaller min_separation or fewer modules")
            cand = rng.uniform(lo, hi, size=(BATCH, 2))
            tries += BATCH
            if k == 0:
                placed[0] = cand[0]
                break
            diff = cand[:, None, :] - placed[None, :k, :]
            ok = np.flatnonzero(np.all(np.einsum("ijk,ijk->ij", diff, diff) >= d2, axis=1))
            if ok.size:
                placed[k] = cand[ok[0]]
                break
    psi = rng.uniform(-math.pi, math.pi, size=n)
    return np.column_stack([placed, psi])
