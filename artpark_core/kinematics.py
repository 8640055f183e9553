"""Kinematics of the center-articulated robot: paper eqs 1–8, the polar transform and geometry.

State conventions (DESIGN.md §1–2):

* Cartesian state ``q = [x, y, psi, phi]`` — P = (x, y) the front axle midpoint, ψ the front
  heading, φ the body angle. Arrays are (4,) or (N, 4).
* Polar state ``p = [e, theta1, theta2, phi]`` in the target frame:
  e = |P|, θ1 = atan2(−y, −x), θ2 = θ1 − ψ, so x = −e cos θ1, y = −e sin θ1, ψ = θ1 − θ2.
* Inputs ``u = [v, omega]``: v the front axle's speed, ω = φ̇.
* Planar poses ``[x, y, heading]`` are (3,) or (N, 3).

All functions are pure and vectorise over a leading axis.
"""

from __future__ import annotations

import math

import numpy as np

from artpark_core.angles import unwrap_to, wrap
from artpark_core.robot import RobotParams

# ---------------------------------------------------------------------------------------------
# eqs 1–8


def steer_denominator(phi: np.ndarray | float, l1: float, l2: float) -> np.ndarray | float:
    """D = l2 + l1·cos φ, the denominator of eqs 3 and 7."""
    return l2 + l1 * np.cos(phi)


def heading_rate(
    phi: np.ndarray | float, v: np.ndarray | float, omega: np.ndarray | float, l1: float, l2: float
) -> np.ndarray | float:
    """ψ̇ = (v·sin φ + l2·ω) / (l2 + l1·cos φ) — eq. 3. Plain floats in, a float out (the
    plant's and the EKF's per-step path)."""
    if isinstance(phi, float) and isinstance(v, float | int) and isinstance(omega, float | int):
        return (v * math.sin(phi) + l2 * omega) / (l2 + l1 * math.cos(phi))
    return (np.sin(phi) * v + l2 * omega) / steer_denominator(phi, l1, l2)


def f(q: np.ndarray, u: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Cartesian kinematics q̇ = f(q, u), eqs 1–4. q (..., 4), u (..., 2) → (..., 4)."""
    q = np.asarray(q, dtype=float)
    u = np.asarray(u, dtype=float)
    psi, phi = q[..., 2], q[..., 3]
    v, omega = u[..., 0], u[..., 1]
    return np.stack(
        [
            v * np.cos(psi),
            v * np.sin(psi),
            heading_rate(phi, v, omega, l1, l2),
            omega * np.ones_like(psi),
        ],
        axis=-1,
    )


def f_polar(p: np.ndarray, u: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Polar kinematics ṗ = f_polar(p, u), eqs 5–8. p (..., 4) [e, θ1, θ2, φ], u (..., 2)."""
    p = np.asarray(p, dtype=float)
    u = np.asarray(u, dtype=float)
    e, th2, phi = p[..., 0], p[..., 2], p[..., 3]
    v, omega = u[..., 0], u[..., 1]
    d = steer_denominator(phi, l1, l2)
    e_dot = -v * np.cos(th2)  # eq. 5
    th1_dot = v * np.sin(th2) / e  # eq. 6
    th2_dot = (np.sin(th2) / e - np.sin(phi) / d) * v - l2 / d * omega  # eq. 7
    return np.stack([e_dot, th1_dot, th2_dot, omega * np.ones_like(e)], axis=-1)  # eq. 8


def to_polar(q: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """Cartesian [x, y, ψ, φ] (target frame) → polar [e, θ1, θ2, φ] (DESIGN §2).

    Angles come from atan2 wrapped to (−π, π]; with ``ref`` (a previous polar state) θ1 and θ2
    are unwrapped against it so that they stay continuous, as the paper integrates them.
    """
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):  # scalar fast path
        x, y, psi, phi = (float(c) for c in q)
        th1 = math.atan2(-y, -x)
        th2 = wrap(th1 - psi)
        if ref is not None:
            th1 = unwrap_to(th1, float(ref[1]))
            th2 = unwrap_to(th2, float(ref[2]))
        return np.array([math.hypot(x, y), th1, th2, phi])
    x, y, psi, phi = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    e = np.hypot(x, y)
    th1 = np.arctan2(-y, -x)
    th2 = np.asarray(wrap(th1 - psi))
    if ref is not None:
        ref = np.asarray(ref, dtype=float)
        th1 = np.asarray(unwrap_to(th1, ref[..., 1]))
        th2 = np.asarray(unwrap_to(th2, ref[..., 2]))
    return np.stack([e, th1, th2, phi], axis=-1)


def from_polar(p: np.ndarray) -> np.ndarray:
    """Polar [e, θ1, θ2, φ] → Cartesian [x, y, ψ, φ]: x = −e cos θ1, y = −e sin θ1, ψ = θ1 − θ2."""
    p = np.asarray(p, dtype=float)
    e, th1, th2, phi = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    return np.stack([-e * np.cos(th1), -e * np.sin(th1), th1 - th2, phi], axis=-1)


# ---------------------------------------------------------------------------------------------
# planar frames


def compose(frame: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Pose(s) given in ``frame`` → world. frame (3,) or (N, 3); local (..., 3) → (..., 3)."""
    frame = np.asarray(frame, dtype=float)
    local = np.asarray(local, dtype=float)
    c, s = np.cos(frame[..., 2]), np.sin(frame[..., 2])
    x = frame[..., 0] + c * local[..., 0] - s * local[..., 1]
    y = frame[..., 1] + s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y, frame[..., 2] + local[..., 2]], axis=-1)


def relative(frame: np.ndarray, world: np.ndarray) -> np.ndarray:
    """World pose(s) → the same pose(s) expressed in ``frame`` (inverse of :func:`compose`).

    The heading is wrapped to (−π, π].
    """
    frame = np.asarray(frame, dtype=float)
    world = np.asarray(world, dtype=float)
    c, s = np.cos(frame[..., 2]), np.sin(frame[..., 2])
    dx = world[..., 0] - frame[..., 0]
    dy = world[..., 1] - frame[..., 1]
    return np.stack(
        [c * dx + s * dy, -s * dx + c * dy, wrap(world[..., 2] - frame[..., 2])], axis=-1
    )


def transform_points(frame: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (M, 2) given in ``frame`` (3,) → world (M, 2)."""
    pts = np.asarray(pts, dtype=float)
    c, s = np.cos(frame[2]), np.sin(frame[2])
    rot = np.array([[c, -s], [s, c]])
    return pts @ rot.T + np.asarray(frame[:2], dtype=float)


# ---------------------------------------------------------------------------------------------
# geometry of one module (DESIGN §1, §4); q is one (4,) state in the world


def front_frame(q: np.ndarray) -> np.ndarray:
    """Pose of the front frame: [x, y, ψ] at P."""
    q = np.asarray(q, dtype=float)
    return q[..., :3].copy()


def rear_heading(q: np.ndarray) -> np.ndarray | float:
    """ψr = ψ − φ."""
    q = np.asarray(q, dtype=float)
    return q[..., 2] - q[..., 3]


def joint(q: np.ndarray, params: RobotParams) -> np.ndarray:
    """J = P − l1·(cos ψ, sin ψ). (..., 4) → (..., 2)."""
    q = np.asarray(q, dtype=float)
    psi = q[..., 2]
    return q[..., :2] - params.l1 * np.stack([np.cos(psi), np.sin(psi)], axis=-1)


def rear_axle(x: float, y: float, psi: float, phi: float, l1: float, l2: float
              ) -> tuple[float, float]:
    """R for one state in plain floats: P − l1·(cos ψ, sin ψ) − l2·(cos ψr, sin ψr)."""
    psr = psi - phi
    return (x - l1 * math.cos(psi) - l2 * math.cos(psr),
            y - l1 * math.sin(psi) - l2 * math.sin(psr))


def rear_frame(q: np.ndarray, params: RobotParams) -> np.ndarray:
    """Pose of the rear frame [Rx, Ry, ψr], R = J − l2·(cos ψr, sin ψr). (..., 4) → (..., 3)."""
    q = np.asarray(q, dtype=float)
    psr = rear_heading(q)
    r = joint(q, params) - params.l2 * np.stack([np.cos(psr), np.sin(psr)], axis=-1)
    return np.concatenate([r, np.asarray(psr)[..., None]], axis=-1)


def front_coupler(q: np.ndarray, params: RobotParams) -> np.ndarray:
    """Tip of the front coupler, ``front_coupler`` ahead of P. → (..., 2)."""
    q = np.asarray(q, dtype=float)
    psi = q[..., 2]
    return q[..., :2] + params.front_coupler * np.stack([np.cos(psi), np.sin(psi)], axis=-1)


def rear_coupler(q: np.ndarray, params: RobotParams) -> np.ndarray:
    """Tip of the rear coupler, ``rear_coupler`` behind R. → (..., 2)."""
    rf = rear_frame(q, params)
    return rf[..., :2] - params.rear_coupler * np.stack(
        [np.cos(rf[..., 2]), np.sin(rf[..., 2])], axis=-1
    )


def beacons_world(q: np.ndarray, params: RobotParams) -> np.ndarray:
    """The three rear beacons in the world: (3, 2) for one state q (4,)."""
    return transform_points(rear_frame(q, params), params.beacons_array())


def body_boxes_local(params: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    """Corners of the front box in the front frame and of the rear box in the rear frame, each
    (4, 2), counter-clockwise.

    The front box spans from just ahead of J (a gap of a tenth of the shorter arm) to
    ``overhang`` beyond P; the rear box from ``overhang`` behind R to just behind J; both
    ``width`` wide. Couplers are not part of the bodies.
    """
    gap = 0.1 * min(params.l1, params.l2)
    hw = params.width / 2
    front_local = np.array(
        [
            [params.overhang, hw],
            [-params.l1 + gap, hw],
            [-params.l1 + gap, -hw],
            [params.overhang, -hw],
        ]
    )
    rear_local = np.array(
        [
            [params.l2 - gap, hw],
            [-params.overhang, hw],
            [-params.overhang, -hw],
            [params.l2 - gap, -hw],
        ]
    )
    return front_local, rear_local


def body_reach(params: RobotParams) -> float:
    """[m] the radius about P of a circle that holds both bodies at any body angle φ: the
    front box's corners lie nearer; the rear box's farthest corner is at most l1 +
    √((l2 + overhang)² + (width/2)²) from P (J is l1 behind P, the corner that far from J)."""
    return params.l1 + math.hypot(params.l2 + params.overhang, params.width / 2)


def outlines(q: np.ndarray, params: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    """Corners of the front and rear body boxes in the world, each (4, 2) (closed by the caller).

    The boxes of :func:`body_boxes_local` placed in the front and rear frames of q (4,).
    """
    front_local, rear_local = body_boxes_local(params)
    return (
        transform_points(front_frame(q), front_local),
        transform_points(rear_frame(q, params), rear_local),
    )


def docking_target(q_leader: np.ndarray, leader: RobotParams, follower: RobotParams) -> np.ndarray:
    """The target frame [x, y, heading] (world) that a leader offers a follower (DESIGN §4).

    Origin: where the follower's P must be for its front coupler to meet the leader's rear
    coupler; +x along the leader's rear heading ψr. A follower docked there has ψ = ψr.
    """
    rf = rear_frame(q_leader, leader)
    back = leader.rear_coupler + follower.front_coupler
    c, s = np.cos(rf[..., 2]), np.sin(rf[..., 2])
    return np.stack([rf[..., 0] - back * c, rf[..., 1] - back * s, rf[..., 2]], axis=-1)


def slot_poses(q_head: np.ndarray, n_slots: int, head: RobotParams, follower: RobotParams
               ) -> np.ndarray:
    """P poses [x, y, heading] (n_slots, 3) of slots 1..n_slots behind a head at ``q_head``
    (4,), for followers of geometry ``follower`` docked straight (φ = 0): each slot the
    docking target (:func:`docking_target`) of the module in the slot before it — the layout
    of a straight chain."""
    out = np.zeros((n_slots, 3))
    q = np.asarray(q_head, dtype=float)
    params = head
    for j in range(n_slots):
        out[j] = docking_target(q, params, follower)
        q = np.array([out[j, 0], out[j, 1], out[j, 2], 0.0])
        params = follower
    return out


def beacons_in_target(leader: RobotParams, follower: RobotParams) -> np.ndarray:
    """The leader's beacons in the target frame it offers ``follower``: (3, 2).

    Fixed by geometry: the rear frame R sits ``rear_coupler + front_coupler`` ahead of the
    target origin along +x.
    """
    back = leader.rear_coupler + follower.front_coupler
    return leader.beacons_array() + np.array([back, 0.0])


def state_in_frame(q: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """A world state [x, y, ψ, φ] expressed in a target frame: [x', y', ψ', φ] (ψ' wrapped)."""
    q = np.asarray(q, dtype=float)
    pose = relative(frame, q[..., :3])
    return np.concatenate([pose, q[..., 3:4]], axis=-1)


def pose_error(q: np.ndarray, frame: np.ndarray) -> tuple[float, float]:
    """(position error [m], |heading error| [rad]) of state q (4,) against a frame (3,)."""
    x, y, psi = float(q[0]), float(q[1]), float(q[2])
    fx, fy, fa = float(frame[0]), float(frame[1]), float(frame[2])
    return math.hypot(x - fx, y - fy), abs(wrap(psi - fa))
