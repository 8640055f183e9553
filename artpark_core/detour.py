"""Detours past a standing body: which neighbours stand, and the via-point beside one.

The safety filter (:mod:`artpark_core.avoidance`) keeps bodies apart and backs a held module
off, but the controllers plan without obstacles: against a body that never moves — a module
lost mid-run whose body stays in the world, the head, a docked or waiting module — the
controller drives straight back at it after every back-off. A module that arms a back-off
against a neighbour that has stood still for :data:`STAND_TIME` therefore drives to a
via-point beside it first (the state machine is in :mod:`modules.robot`); this file holds the
pure parts.

**Standing** (:class:`Stillness`). Per sensed neighbour, the pose it had when it last moved
(the anchor) and how long since: it moved when its sensed P left the anchor by more than
:data:`STAND_TOL` or its heading or body angle turned by more than :data:`STAND_TURN` (a module
can fold its body with P fixed). A neighbour out of sight is forgotten: seen again, it starts
anew as not standing. The tolerances are well above the sensing noise (``avoidance.sigma``,
2 mm and 0.02 rad by default) and well below a step of driving at any useful speed over
:data:`STAND_TIME`.

**Via-point** (:func:`via_point`). Take the line from the module's centre (the mean of its two
covering-circle centres, :func:`~artpark_core.avoidance.cover_centres`) to the blocker's
centre, direction t, and its normal n (t turned +90°). The via-point lies abreast of the
blocker's centre along t and, across, on side σ ∈ {+1, −1}, beyond the blocker's farthest
covering circle on that side by both covering radii plus ``margin``:

    via = c_b + σ·(max_k σ·n·(c_k − c_b) + r_b + r_own + margin)·n

so the module's own covers, wherever they sit along t with the body straight and along t,
clear the blocker's by ``margin``. Its heading is t if the module was driving forward (it
drives past forward), t + π if in reverse (it drives past in reverse).

**Virtual target** (:func:`virtual_target`). The module drives past with its own controller
aimed at a target :data:`LEAD` beyond the via-point along t, with the via-point's heading: the
``docking`` controller first makes for its pre-dock point that far behind the target — the
via-point itself — and then follows the straight line on through it, past the blocker; aimed
at the via-point itself it would first make for a point 0.8 m short of it, typically behind
the module, and loop.

**Past** (:func:`passed`). The detour is over once the blocker is behind the module along t:
every own covering circle at least both radii beyond every one of the blocker's (measured
along t), so that the task's controller plans afresh from where the blocker no longer stands
between the module and the line it came along.

**When, which side** (:func:`choose_via`). Only a blocker in the way: within
:data:`AHEAD_CONE` of the direction the module was driving (its heading, reversed for a
reversing command) — a body beside the module is no obstacle to drive past along the line to
it (the plain back-off deals with a path that curves into it). The side whose via-point is
nearer the module's goal (its staging pose, its docking target) when the goal is known, else
the side its travel already leans to (the sign of n·(travel direction)); a side whose
via-point, the module standing there straight, would put its covers within
``DEFAULT_MARGIN`` of another neighbour's is not taken; neither free → no detour (the plain
back-off goes on).

Pure numpy, no I/O. Poses: [x, y, heading]; states [x, y, ψ, φ].
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from artpark_core.angles import wrap
from artpark_core.avoidance import DEFAULT_MARGIN, cover, cover_centres
from artpark_core.controllers.docking import DockingTuning
from artpark_core.robot import RobotParams

STAND_TOL = 0.03
"""[m] a neighbour whose sensed P stays within this of its anchor has not moved (15 × the
default sensing noise)."""
STAND_TURN = 0.15
"""[rad] nor has one whose heading and body angle stay within this of the anchor's."""
STAND_TIME = 3.0
"""[s] still this long → standing: longer than a held module takes to back off (``stuck_time``
1.5 s, twice that against a lower-priority one), so two modules held by each other do not
take one another for standing bodies."""
LEAD = DockingTuning().predock
"""[m] the virtual target lies this far beyond the via-point: the docking controller's pre-dock
distance, so that its pre-dock point is the via-point."""
AHEAD_CONE = math.radians(60.0)
"""A blocker is in the way when the line to it is within this of the travel direction."""
VIA_MARGIN = 0.15
"""[m] the via-point's clearance beyond both covering radii and the blocker's extent: three
times the filter's margin, so that the filter lets the module pass at speed."""


class Stillness:
    """How long each sensed neighbour has stood still (see the module doc)."""

    def __init__(self, period: float, tol: float = STAND_TOL, turn: float = STAND_TURN) -> None:
        self.period = period
        self.tol = tol
        self.turn = turn
        self._anchor: dict[str, np.ndarray] = {}
        self._still: dict[str, float] = {}

    def update(self, neighbours: Mapping[str, np.ndarray]) -> None:
        """One step's sensed neighbours (id → [x, y, ψ, φ]); those not among them are
        forgotten."""
        for m in list(self._anchor):
            if m not in neighbours:
                del self._anchor[m], self._still[m]
        for m, q in neighbours.items():
            q = np.asarray(q, dtype=float)
            a = self._anchor.get(m)
            if (a is None or math.hypot(q[0] - a[0], q[1] - a[1]) > self.tol
                    or abs(float(wrap(q[2] - a[2]))) > self.turn
                    or abs(float(q[3] - a[3])) > self.turn):
                self._anchor[m], self._still[m] = q.copy(), 0.0
            else:
                self._still[m] += self.period

    def still_for(self, module: str) -> float:
        """[s] since ``module`` last moved (0 for one not sensed)."""
        return self._still.get(module, 0.0)

    def standing(self, module: str, time: float = STAND_TIME) -> bool:
        """``module`` has stood still for at least ``time``."""
        return self.still_for(module) >= time - 1e-9


def _centre(q: np.ndarray, params: RobotParams) -> np.ndarray:
    """The module's centre: the mean of its two covering-circle centres."""
    return cover_centres(np.asarray(q, dtype=float), params).mean(axis=0)


def detour_line(q: np.ndarray, params: RobotParams, blocker: np.ndarray,
                blocker_params: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    """(t, n): the unit direction from the module's centre to the blocker's, and t turned
    +90°."""
    d = _centre(blocker, blocker_params) - _centre(q, params)
    dist = math.hypot(*d)
    t = d / dist if dist > 1e-9 else np.array([math.cos(q[2]), math.sin(q[2])])
    return t, np.array([-t[1], t[0]])


def travel_direction(q: np.ndarray, reverse: bool) -> np.ndarray:
    """The unit direction a module at ``q`` drives in: its heading, or against it."""
    return (-1.0 if reverse else 1.0) * np.array([math.cos(q[2]), math.sin(q[2])])


def via_point(q: np.ndarray, params: RobotParams, blocker: np.ndarray,
              blocker_params: RobotParams, side: float, reverse: bool = False,
              margin: float = VIA_MARGIN) -> np.ndarray:
    """The via-point [x, y, heading] beside ``blocker`` (4,) on ``side`` (+1: along n, the
    left of the line from the module at ``q`` (4,) to the blocker; −1: the right), for a
    module that drives past forward (heading t) or in ``reverse`` (heading t + π)."""
    t, n = detour_line(q, params, blocker, blocker_params)
    circles = cover_centres(np.asarray(blocker, dtype=float), blocker_params)  # (2, 2)
    c_b = circles.mean(axis=0)
    extent = max(float(side * n @ (c - c_b)) for c in circles)
    across = extent + cover(blocker_params)[2] + cover(params)[2] + margin
    xy = c_b + side * across * n
    heading = math.atan2(t[1], t[0]) + (math.pi if reverse else 0.0)
    return np.array([xy[0], xy[1], float(wrap(heading))])


def virtual_target(via: np.ndarray, reverse: bool = False, lead: float = LEAD) -> np.ndarray:
    """The target [x, y, heading] a controller is aimed at to drive through ``via`` (3,):
    ``lead`` beyond it in the direction of travel (its heading, or against it in
    ``reverse``)."""
    d = (-lead if reverse else lead) * np.array([math.cos(via[2]), math.sin(via[2])])
    return np.array([via[0] + d[0], via[1] + d[1], via[2]])


def passed(q: np.ndarray, params: RobotParams, blocker: np.ndarray,
           blocker_params: RobotParams, line: np.ndarray) -> bool:
    """Whether the module at ``q`` (4,) is past ``blocker`` (4,) along the unit ``line`` (2,):
    its covering circles all at least both radii beyond the blocker's, along the line."""
    own = cover_centres(np.asarray(q, dtype=float), params) @ line
    theirs = cover_centres(np.asarray(blocker, dtype=float), blocker_params) @ line
    return float(own.min() - theirs.max()) >= cover(params)[2] + cover(blocker_params)[2]


def via_is_free(via: np.ndarray, params: RobotParams, others: np.ndarray,
                others_params: Sequence[RobotParams], margin: float = DEFAULT_MARGIN) -> bool:
    """Whether the module standing straight at ``via`` keeps its covers ``margin`` clear of
    every neighbour in ``others`` (K, 4)."""
    own = cover_centres(np.array([via[0], via[1], via[2], 0.0]), params)  # (2, 2)
    r = cover(params)[2]
    for qk, pk in zip(np.asarray(others, dtype=float).reshape(-1, 4), others_params,
                      strict=True):
        theirs = cover_centres(qk, pk)
        gap = np.hypot(*(own[:, None, :] - theirs[None, :, :]).transpose(2, 0, 1))
        if float(gap.min()) < r + cover(pk)[2] + margin:
            return False
    return True


def choose_via(q: np.ndarray, params: RobotParams, blocker: int, others: np.ndarray,
               others_params: Sequence[RobotParams], goal: np.ndarray | None = None,
               reverse: bool = False, margin: float = VIA_MARGIN) -> np.ndarray | None:
    """The via-point past neighbour ``blocker`` (an index into ``others`` (K, 4)) for the
    module at ``q`` (4,) driving forward (or in ``reverse``) for ``goal`` (2,) (None:
    unknown): the free side nearer the goal, else the side its travel leans to (module doc);
    None when the blocker is not in the way or neither side is free."""
    others = np.asarray(others, dtype=float).reshape(-1, 4)
    qb, pb = others[blocker], others_params[blocker]
    t, n = detour_line(q, params, qb, pb)
    travel = travel_direction(q, reverse)
    if float(travel @ t) < math.cos(AHEAD_CONE):
        return None
    vias = {s: via_point(q, params, qb, pb, s, reverse, margin) for s in (1.0, -1.0)}
    if goal is not None:
        g = np.asarray(goal, dtype=float)[:2]
        sides = sorted(vias, key=lambda s: float(np.hypot(*(vias[s][:2] - g))))
    else:
        sides = [1.0, -1.0] if float(n @ travel) >= 0 else [-1.0, 1.0]
    for s in sides:
        if via_is_free(vias[s], params, others, others_params):
            return vias[s]
    return None
