"""Which module heads the chain and in which order the others follow (pure logic).

Chain slots: slot 0 is the head, standing where it is; slot j ≥ 1 is the docking target
(DESIGN §4) offered by the module in slot j − 1, assuming a straight chain (every follower
docked with φ = 0, so it takes the heading of its leader's rear body). The cost of putting
module i in slot j is the straight-line distance from its front axle P to the slot's P; with
``order: auto`` the followers are assigned to slots by :func:`scipy.optimize.linear_sum_assignment`
(least total travel), and with ``head: auto`` every module is tried as the head and the least
total travel wins (ties: the first in config order).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from artpark_core.avoidance import cover, cover_centres
from artpark_core.kinematics import compose, relative, slot_poses
from artpark_core.occlusion import hidden_beacons
from artpark_core.robot import RobotParams


def staging_poses(slots: np.ndarray, back: float, side: float, toe: float = 0.0,
                  first: int = 0) -> np.ndarray:
    """Staging poses [x, y, heading] (n, 3) for slots (n, 3) (:func:`slot_poses`): each slot
    moved ``back`` against its heading and ``side`` across it, to the left for the chain's
    first slot, the right for the second, and so on, and turned ``toe`` [rad] towards the
    chain's line. ``first``: the chain's index of ``slots[0]`` (0: the head's follower), so
    that slots laid behind a part of the chain keep their sides.

    Turned in, a follower waiting there sees its way in as the docking controller's straight
    final stage does (``DockingTuning.enter_heading_deg``): it comes in at once, even when the
    chain built so far bends a little off the line that was predicted.

    With the default geometry the slots are 0.3 m apart, so a follower waiting at its staging
    pose stands 0.3 m + back behind its leader's, on the other side of the chain's line, and
    the path from there into its slot (forward and across) runs through no other follower's
    staging pose: the next one waits behind it on the far side, the one after that 0.6 m
    farther back on its own side.
    """
    slots = np.asarray(slots, dtype=float).reshape(-1, 3)
    c, s = np.cos(slots[:, 2]), np.sin(slots[:, 2])
    sign = np.where((first + np.arange(len(slots))) % 2 == 0, 1.0, -1.0)
    out = slots.copy()
    out[:, 0] += -back * c - sign * side * s
    out[:, 1] += -back * s + sign * side * c
    out[:, 2] -= sign * np.copysign(toe, side)  # towards the line, on either side
    return out


def travel_cost(positions: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """Distance matrix (N, M) from module positions (N, 2) to slot positions (M, ≥2)."""
    d = positions[:, None, :2] - slots[None, :, :2]
    return np.hypot(d[..., 0], d[..., 1])


def goals(slots: np.ndarray, staging: tuple[float, float] | None) -> np.ndarray:
    """Where each slot's follower drives first: the slot itself (sequential), or (parallel,
    ``staging`` = (back, side)) its staging pose — except the first slot's, whose leader, the
    head, stands from the start, so its follower docks at once."""
    if staging is None or len(slots) == 0:
        return slots
    out = staging_poses(slots, *staging)
    out[0] = slots[0]
    return out


def order_behind(head_id: str, ids: Sequence[str], q0: Mapping[str, np.ndarray],
                 robots: Mapping[str, RobotParams], slot_robot: RobotParams,
                 staging: tuple[float, float] | None = None) -> tuple[list[str], float]:
    """Least-travel order (head first) of ``ids`` behind ``head_id``, and its total travel [m]
    to the followers' first goals (:func:`goals`)."""
    rest = [m for m in ids if m != head_id]
    if not rest:
        return [head_id], 0.0
    slots = goals(slot_poses(q0[head_id], len(rest), robots[head_id], slot_robot), staging)
    order, cost = least_travel(rest, q0, slots)
    return [head_id, *order], cost


def least_travel(modules: Sequence[str], q: Mapping[str, np.ndarray], goal: np.ndarray
                 ) -> tuple[list[str], float]:
    """``modules`` assigned one each to the goals (len(modules), ≥2) by least total straight-line
    travel of their P (:func:`scipy.optimize.linear_sum_assignment`): the module of each goal,
    in goal order, and the total [m]."""
    from scipy.optimize import linear_sum_assignment  # (0.4 s to load: when first needed)

    pos = np.array([np.asarray(q[m], dtype=float)[:2] for m in modules])
    cost = travel_cost(pos, goal)
    rows, cols = linear_sum_assignment(cost)
    out = [""] * len(modules)
    for r, c in zip(rows, cols, strict=True):
        out[c] = modules[r]
    return out, float(cost[rows, cols].sum())


def plan_chain(ids: Sequence[str], q0: Mapping[str, np.ndarray],
               robots: Mapping[str, RobotParams], slot_robot: RobotParams,
               head: str = "auto", order: Sequence[str] | str = "auto",
               staging: tuple[float, float] | None = None) -> list[str]:
    """The chain to build, head first.

    ``order`` a list: taken as it is. Otherwise ``head`` (an id, or ``auto``: the head of least
    total travel) with the followers in least-travel order behind it — travel to the slots, or
    with ``staging`` (parallel assembly: (back, side)) to the staging poses (:func:`goals`), so
    that a module on one side of the chain's line tends to wait on that side.
    """
    if not isinstance(order, str):
        if sorted(order) != sorted(ids):
            raise ValueError("order must list every module exactly once")
        return list(order)
    if order != "auto":
        raise ValueError(f"order must be a list or 'auto', got {order!r}")
    heads = list(ids) if head == "auto" else [head]
    best: tuple[float, list[str]] | None = None
    for h in heads:
        if h not in ids:
            raise ValueError(f"unknown head {h!r}")
        chain, cost = order_behind(h, ids, q0, robots, slot_robot, staging)
        if best is None or cost < best[0] - 1e-12:
            best = (cost, chain)
    assert best is not None
    return best[1]


def plan_rest(order: Sequence[str], rest: Sequence[str], q: Mapping[str, np.ndarray],
              robots: Mapping[str, RobotParams], slot_robot: RobotParams,
              staging: tuple[float, float] | None = None, first_stands: bool = False
              ) -> tuple[list[str], float]:
    """A re-plan: the chain ``order`` (head first, kept as it is) extended by the modules
    ``rest`` in least-travel order from where they are now (``q``: their states), to the next
    slots behind its tail — or, with ``staging``, to those slots' staging poses, except the
    first one's when ``first_stands`` (its leader, the tail, stands: that follower docks at
    once). → (the whole new order, its total travel [m])."""
    if not rest:
        return list(order), 0.0
    n = len(order) + len(rest) - 1
    slots = slot_poses(q[order[0]], n, robots[order[0]], slot_robot)[len(order) - 1:]
    goal = slots if staging is None else staging_poses(slots, *staging)
    if staging is not None and first_stands:
        goal[0] = slots[0]
    tail, cost = least_travel(rest, q, goal)
    return [*order, *tail], cost


BLOCK_MARGIN = 0.02
"""[m] a slot counts as blocked when a body there would come this close to an obstacle's."""
APPROACH = (0.0, 0.2, 0.4, 0.6)
"""[m] the approach to a slot: a follower's body at the slot and this far behind it (the last
straight run of a docking) must be clear."""


STAGING_RUN = (0.0, 0.2, 0.4, 0.6, 0.8)
"""[m] the run into a staging pose: a follower's body there and this far behind it — up to the
docking controller's pre-dock distance, the point it makes for first — must be clear."""
STAGING_WIDEN = (1.5, 2.0, 2.5, 3.0)
"""A staging pose whose run a lost body blocks moves out across the chain's line to this many
times ``staging.side``: on its own side first, then on the other."""
STAGING_APART = 0.45
"""[m] …and only to where it keeps this far (centre to centre) from every other staging pose."""


def run_blocked(pose: np.ndarray, robot: RobotParams, runs: Sequence[float],
                q: Mapping[str, np.ndarray], robots: Mapping[str, RobotParams],
                obstacles: Sequence[str], margin: float = BLOCK_MARGIN) -> bool:
    """Whether a body of geometry ``robot`` at ``pose`` [x, y, heading] (3,), or that far
    behind it for each distance of ``runs`` (straight, φ = 0), comes within ``margin`` of one
    of the ``obstacles`` (bodies where ``q`` has them), by their covering circles
    (:func:`artpark_core.avoidance.cover`)."""
    x, y, h = (float(c) for c in pose[:3])
    r_own = cover(robot)[2]
    for back in runs:
        cs = cover_centres(np.array([x - back * np.cos(h), y - back * np.sin(h), h, 0.0]), robot)
        for m in obstacles:
            co = cover_centres(np.asarray(q[m], dtype=float), robots[m])
            d = np.hypot(*(cs[:, None, :] - co[None, :, :]).reshape(-1, 2).T)
            if np.any(d < r_own + cover(robots[m])[2] + margin):
                return True
    return False


WAY_MARGIN = 0.15
"""[m] a module stands in a follower's way in when its body comes this close to the
follower's on it: more than the safety filter's margin, so that the follower is not held."""
WAY_POINTS = 6
"""Poses sampled on the straight line from a staging pose to its slot."""


def in_the_way(slot: np.ndarray, start: np.ndarray, robot: RobotParams,
               q: Mapping[str, np.ndarray], robots: Mapping[str, RobotParams],
               candidates: Sequence[str], staging: bool = True) -> list[str]:
    """The ``candidates`` (standing where ``q`` has them) whose bodies come within
    :data:`WAY_MARGIN` of a follower of geometry ``robot`` on its way in: at ``start`` (3,)
    — with ``staging``, its staging pose and the run into it (:data:`STAGING_RUN`) —, on the
    straight line from there to its ``slot`` (3,) (heading along the slot) and on the slot's
    last run (:data:`APPROACH`). A module standing there would hold the follower (the filter)
    or hide its leader's beacons from it, for as long as it stands."""
    slot, start = np.asarray(slot, dtype=float), np.asarray(start, dtype=float)
    runs = STAGING_RUN if staging else (0.0,)
    line = [np.array([*(start[:2] + (slot[:2] - start[:2]) * f), slot[2]])
            for f in np.linspace(0.0, 1.0, WAY_POINTS)]
    out = []
    for m in candidates:
        if (run_blocked(start, robot, runs, q, robots, [m], WAY_MARGIN)
                or run_blocked(slot, robot, APPROACH, q, robots, [m], WAY_MARGIN)
                or any(run_blocked(p, robot, (0.0,), q, robots, [m], WAY_MARGIN)
                       for p in line)):
            out.append(m)
    return out


def blocked_slot(order: Sequence[str], first: int, q: Mapping[str, np.ndarray],
                 robots: Mapping[str, RobotParams], slot_robot: RobotParams,
                 obstacles: Sequence[str]) -> int | None:
    """The first slot of ``order`` from index ``first`` on where a docked follower — or one on
    its last straight run in (:data:`APPROACH`) — would overlap one of the ``obstacles``
    (modules whose bodies stay where ``q`` has them: lost ones), by their covering circles
    (:func:`artpark_core.avoidance.cover`) within :data:`BLOCK_MARGIN`; None when every such
    slot is clear."""
    if len(order) < 2 or not obstacles:
        return None
    slots = slot_poses(q[order[0]], len(order) - 1, robots[order[0]], slot_robot)
    for j in range(max(first, 1), len(order)):
        if run_blocked(slots[j - 1], slot_robot, APPROACH, q, robots, obstacles):
            return j
    return None


def clear_staging(slots: np.ndarray, back: float, side: float, q: Mapping[str, np.ndarray],
                  robots: Mapping[str, RobotParams], slot_robot: RobotParams,
                  obstacles: Sequence[str], toe: float = 0.0, first: int = 0) -> np.ndarray:
    """:func:`staging_poses` of ``slots`` (n, 3), each moved out of the way of the
    ``obstacles`` where one blocks its run in (:data:`STAGING_RUN`): to the first of
    :data:`STAGING_WIDEN` (own side, then the other) whose run is clear and that keeps
    :data:`STAGING_APART` from the other staging poses; left where it is when none is.
    ``toe`` and ``first`` as for :func:`staging_poses`.

    A follower drives to its staging pose with the docking controller, which first makes for
    a point its pre-dock distance behind it: a lost body there is a target it can never reach
    (it detours past the body, turns back for the point and meets the body again)."""
    poses = staging_poses(slots, back, side, toe, first)
    if not obstacles:
        return poses
    for j in range(len(poses)):
        if not run_blocked(poses[j], slot_robot, STAGING_RUN, q, robots, obstacles):
            continue
        others = np.delete(poses[:, :2], j, axis=0)
        own = 1.0 if (first + j) % 2 == 0 else -1.0
        for sign in (own, -own):
            for k in STAGING_WIDEN:
                cand = staging_poses(slots[j:j + 1], back, sign * k * side, toe)[0]
                if run_blocked(cand, slot_robot, STAGING_RUN, q, robots, obstacles):
                    continue
                if len(others) and np.min(np.hypot(*(others - cand[:2]).T)) < STAGING_APART:
                    continue
                poses[j] = cand
                break
            else:
                continue
            break
    return poses


ROUTE_SIDE = 1.0
"""[m] a follower routed round the chain's line passes this far beside it."""
ROUTE_WIDTH = 0.5
"""[m] the chain's corridor: this far either side of its line, from the head's P back to a
follower's slot — where the followers ahead of it stage, wait and dock."""
ROUTE_CLEAR = 0.2
"""[m] …starting this far behind the head's P (the head alone a follower passes by its detour)."""
ROUTE_PAST = 0.8
"""[m] the last via-point lies this far behind the staging pose (its docking controller's
pre-dock distance), beside the line: from there the follower comes in forward."""


def _crosses(a: np.ndarray, b: np.ndarray, x_lo: float, x_hi: float) -> bool:
    """Whether the straight leg from a to b (head frame, (2,)) runs through the corridor
    x_lo < x < x_hi, |y| < :data:`ROUTE_WIDTH`: the clipping test of the camera's sight
    lines (:func:`artpark_core.occlusion.hidden_beacons`), with no tolerance."""
    w = ROUTE_WIDTH
    corridor = np.array([[[x_lo, -w], [x_hi, -w], [x_hi, w], [x_lo, w]]])
    return bool(hidden_beacons(a, b[None, :], corridor, tol=0.0)[0])


def route_round(start: np.ndarray, pose: np.ndarray, head: np.ndarray,
                slot: np.ndarray) -> list[list[float]]:
    """Via-points [x, y, heading] (world, 0–2 of them) for a follower at ``start`` (≥ 2,) on its
    way to its staging ``pose`` (3,) behind its ``slot`` (3,), the head at ``head`` (≥ 3,).

    Where the straight way from ``start`` to ``pose`` runs through the chain's corridor ahead
    of the follower's slot (:data:`ROUTE_WIDTH` either side of the line from
    :data:`ROUTE_CLEAR` behind the head's P back to the slot) — the followers ahead of it stage,
    wait and dock there, and the docking controller plans without bodies — it goes round:
    to a point :data:`ROUTE_PAST` behind its staging pose, :data:`ROUTE_SIDE` beside the line on
    the side it starts on, and first out to that side where even that way would cross the
    corridor (it starts in front of the head, or beside the line). Every via-point faces along
    the chain, towards the head, as the staging pose does. None is needed where no follower's
    slot lies ahead of its own (the head's follower)."""
    frame = np.asarray(head, dtype=float)[:3]
    loc = relative(frame, np.array([[*np.asarray(start, dtype=float)[:2], 0.0],
                                    [*np.asarray(pose, dtype=float)[:2], 0.0],
                                    [*np.asarray(slot, dtype=float)[:2], 0.0]]))
    a, b, x_slot = loc[0, :2], loc[1, :2], float(loc[2, 0])
    x_lo, x_hi = x_slot + 0.5 * ROUTE_WIDTH, -ROUTE_CLEAR
    if x_lo >= x_hi or not _crosses(a, b, x_lo, x_hi):
        return []
    side = float(np.sign(a[1]) or np.sign(b[1]) or 1.0)
    last = np.array([b[0] - ROUTE_PAST, side * ROUTE_SIDE])
    vias = [last]
    if _crosses(a, last, x_lo, x_hi):
        vias.insert(0, np.array([a[0], side * ROUTE_SIDE]))
    out = compose(frame, np.array([[v[0], v[1], 0.0] for v in vias]))
    return [[float(c) for c in p] for p in out]


def chain_travel(chain: Sequence[str], q0: Mapping[str, np.ndarray],
                 robots: Mapping[str, RobotParams], slot_robot: RobotParams) -> float:
    """Total straight-line travel [m] of a given chain (head first) into its slots."""
    if len(chain) < 2:
        return 0.0
    slots = slot_poses(q0[chain[0]], len(chain) - 1, robots[chain[0]], slot_robot)
    pos = np.array([np.asarray(q0[m], dtype=float)[:2] for m in chain[1:]])
    return float(np.hypot(*(pos - slots[:, :2]).T).sum())
