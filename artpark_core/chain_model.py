"""An assembled chain that drives as one robot: N modules joined by passive pins at their
coupler tips (pure: numpy only).

Each module is the paper's robot (eqs 1–4): a front body with its axle at P, a rear body with
its axle at R, the active joint J between them (φ), input u = (v, ω) — v the speed of P along
ψ, ω = φ̇. Module i + 1's front coupler tip is pinned to module i's rear coupler tip; the pin
turns freely (the *coupler angle* βᵢ = ψrᵢ − ψᵢ₊₁, the leader's rear heading minus the
follower's front heading). The chain is then a general off-axle trailer system: 2N bodies with
one no-slip axle each, and its minimal state

    z = [x₀, y₀, ψ₀, φ₀ … φ_{N−1}, β₀ … β_{N−2}]    (2N + 2,)

(the head's P and heading, every joint, every coupler angle) has exactly two degrees of
freedom for any N: the head's (v₀, ω₀) are the inputs, and every follower's (vᵢ, ωᵢ) follows
from its leader's rear-axle motion (:func:`follower_motion`, the off-axle recursion) and its
own no-slip rear axle (eq. 3 solved for ω). Driving forward the coupler angles settle (time
constant ≈ coupler offset / speed); in reverse they diverge.

Steady circles (:func:`steady_circle`): with the head's P on a circle of radius R_P, each body
turns about the same centre, so the rear axle runs on √(R_P² + l1² − l2²), the next P on
√(R_R² + c_r² − c_f²), and φ = atan(l1/R_P) + atan(l2/R_R), β = atan(c_r/R_R) + atan(c_f/R_Pf).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from artpark_core.kinematics import heading_rate, steer_denominator
from artpark_core.robot import RobotParams


def state_size(n: int) -> int:
    """Length of the minimal state of an n-module chain: 2n + 2."""
    return 2 * n + 2


def split_state(z: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(head pose [x, y, ψ] (3,), joints φ (n,), coupler angles β (n − 1,)) of ``z``."""
    z = np.asarray(z, dtype=float)
    return z[:3], z[3:3 + n], z[3 + n:3 + 2 * n - 1]


def poses(z: np.ndarray, params: Sequence[RobotParams]) -> np.ndarray:
    """Every module's state q = [x, y, ψ, φ] (n, 4) from the chain state ``z`` (head first):
    each follower's P lies its front coupler behind the pin, the pin its leader's rear coupler
    behind the leader's rear axle."""
    n = len(params)
    head, phi, beta = split_state(z, n)
    out = np.zeros((n, 4))
    x, y, psi = (float(c) for c in head)
    for i, p in enumerate(params):
        out[i] = (x, y, psi, phi[i])
        if i == n - 1:
            break
        psr = psi - phi[i]
        # rear axle, then the pin, then the follower's P
        rx = x - p.l1 * math.cos(psi) - p.l2 * math.cos(psr)
        ry = y - p.l1 * math.sin(psi) - p.l2 * math.sin(psr)
        px, py = rx - p.rear_coupler * math.cos(psr), ry - p.rear_coupler * math.sin(psr)
        psi = psr - beta[i]
        f = params[i + 1].front_coupler
        x, y = px - f * math.cos(psi), py - f * math.sin(psi)
    return out


def from_poses(q: np.ndarray) -> np.ndarray:
    """The chain state of module states ``q`` (n, 4) (head first); the inverse of
    :func:`poses` for a chain whose couplers meet."""
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    beta = [math.remainder(float(q[i, 2] - q[i, 3] - q[i + 1, 2]), math.tau)
            for i in range(len(q) - 1)]
    return np.concatenate([q[0, :3], q[:, 3], beta])


def follower_motion(v_r: float, psidot_r: float, beta: float, rear_coupler: float,
                    front_coupler: float) -> tuple[float, float]:
    """The off-axle recursion: a leader's rear axle moving at ``v_r`` along its rear heading
    and turning at ``psidot_r`` carries the pin ``rear_coupler`` behind it; a follower whose
    front axle P lies ``front_coupler`` behind the pin, heading β off the leader's rear
    heading, can only roll along its heading (no slip at P). → (v, ψ̇) of the follower's P:

        v = v_r cos β + c_r ψ̇_r sin β,   ψ̇ = (v_r sin β − c_r ψ̇_r cos β) / c_f."""
    sb, cb = math.sin(beta), math.cos(beta)
    return (v_r * cb + rear_coupler * psidot_r * sb,
            (v_r * sb - rear_coupler * psidot_r * cb) / front_coupler)


def joint_rate_for(psidot: float, v: float, phi: float, params: RobotParams) -> float:
    """The joint rate ω that makes a module whose P moves at ``v`` turn its front at
    ``psidot`` (eq. 3 solved for ω)."""
    return (psidot * steer_denominator(phi, params.l1, params.l2) - v * math.sin(phi)) / params.l2


def rear_motion(v: float, psidot: float, omega: float, phi: float, params: RobotParams
                ) -> tuple[float, float]:
    """The rear axle's speed along the rear heading and the rear heading's rate, of a module
    whose P moves at ``v`` and turns at ``psidot`` with joint rate ``omega``:
    v_r = v cos φ + l1 ψ̇ sin φ, ψ̇_r = ψ̇ − ω."""
    return v * math.cos(phi) + params.l1 * psidot * math.sin(phi), psidot - omega


@dataclass(frozen=True)
class Motion:
    """What every module does at one instant: commands (n, 2) [v, ω], front heading rates
    ψ̇ (n,), rear-axle speeds and rear heading rates (n,)."""

    u: np.ndarray
    psidot: np.ndarray
    v_rear: np.ndarray
    psidot_rear: np.ndarray


def motion(phi: np.ndarray, beta: np.ndarray, u_head: Sequence[float],
           params: Sequence[RobotParams]) -> Motion:
    """Every module's command from the head's (v₀, ω₀), its joints φ (n,) and the coupler
    angles β (n − 1,): the recursion down the chain (:func:`follower_motion`, then
    :func:`joint_rate_for` and :func:`rear_motion` for each follower)."""
    n = len(params)
    u = np.zeros((n, 2))
    psidot, v_r, pr = np.zeros(n), np.zeros(n), np.zeros(n)
    v, omega = float(u_head[0]), float(u_head[1])
    p0 = params[0]
    psidot[0] = heading_rate(float(phi[0]), v, omega, p0.l1, p0.l2)
    u[0] = v, omega
    v_r[0], pr[0] = rear_motion(v, float(psidot[0]), omega, float(phi[0]), p0)
    for i in range(1, n):
        p, lead = params[i], params[i - 1]
        v, psidot[i] = follower_motion(float(v_r[i - 1]), float(pr[i - 1]), float(beta[i - 1]),
                                       lead.rear_coupler, p.front_coupler)
        omega = joint_rate_for(float(psidot[i]), v, float(phi[i]), p)
        u[i] = v, omega
        v_r[i], pr[i] = rear_motion(v, float(psidot[i]), omega, float(phi[i]), p)
    return Motion(u=u, psidot=psidot, v_rear=v_r, psidot_rear=pr)


def zdot(z: np.ndarray, u_head: Sequence[float], params: Sequence[RobotParams]) -> np.ndarray:
    """ż of the chain state: the head's eqs 1–3, φ̇ᵢ = ωᵢ, β̇ᵢ = ψ̇rᵢ − ψ̇ᵢ₊₁."""
    n = len(params)
    head, phi, beta = split_state(z, n)
    m = motion(phi, beta, u_head, params)
    psi = float(head[2])
    v0 = m.u[0, 0]
    return np.concatenate([[v0 * math.cos(psi), v0 * math.sin(psi), m.psidot[0]], m.u[:, 1],
                           m.psidot_rear[:-1] - m.psidot[1:]])


def rk4(z: np.ndarray, u_head: Sequence[float], dt: float, params: Sequence[RobotParams]
        ) -> np.ndarray:
    """One RK4 step of the chain state with the head's command held."""
    z = np.asarray(z, dtype=float)
    k1 = zdot(z, u_head, params)
    k2 = zdot(z + dt / 2 * k1, u_head, params)
    k3 = zdot(z + dt / 2 * k2, u_head, params)
    k4 = zdot(z + dt * k3, u_head, params)
    return z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


# ---------------------------------------------------------------------------------------------
# following a path of given curvature


def head_command(v: float, curvature: float, phi0: float, params: RobotParams
                 ) -> tuple[float, float]:
    """The head's (v, ω) that make its P follow a path of ``curvature`` [1/m] at speed ``v``:
    ψ̇₀ = v κ (eq. 3 solved for ω)."""
    return v, joint_rate_for(v * curvature, v, phi0, params)


def drive(z0: np.ndarray, speed: float, curvature: Callable[[float], float], duration: float,
          dt: float, params: Sequence[RobotParams]) -> tuple[np.ndarray, np.ndarray]:
    """Drive the chain from ``z0`` for ``duration`` s at ``speed``, its head's P following the
    path of ``curvature(s)`` (s: arc length driven) → (times (K,), chain states (K, 2n + 2))."""
    steps = int(round(duration / dt))
    zs = np.zeros((steps + 1, len(z0)))
    zs[0] = z0
    for k in range(steps):
        u = head_command(speed, curvature(speed * k * dt), float(zs[k, 3]), params[0])
        zs[k + 1] = rk4(zs[k], u, dt, params)
    return np.arange(steps + 1) * dt, zs


@dataclass(frozen=True)
class SteadyCircle:
    """Every module on a steady circle: the radii [m] of each module's P and rear axle R
    about the common centre, each joint φ and each coupler angle β [rad]."""

    r_front: np.ndarray
    r_rear: np.ndarray
    phi: np.ndarray
    beta: np.ndarray

    @property
    def off_tracking(self) -> float:
        """[m] how far the last rear axle runs outside the head's P (negative: inside)."""
        return float(self.r_rear[-1] - self.r_front[0])


def steady_circle(radius: float, params: Sequence[RobotParams]) -> SteadyCircle:
    """The steady state of a chain whose head's P runs on a circle of ``radius`` (module
    docstring), turning left."""
    n = len(params)
    rp, rr = np.zeros(n), np.zeros(n)
    phi, beta = np.zeros(n), np.zeros(n - 1)
    r = radius
    for i, p in enumerate(params):
        rp[i] = r
        rr[i] = math.sqrt(r * r + p.l1 ** 2 - p.l2 ** 2)
        phi[i] = math.atan2(p.l1, r) + math.atan2(p.l2, rr[i])
        if i < n - 1:
            f = params[i + 1].front_coupler
            r = math.sqrt(rr[i] ** 2 + p.rear_coupler ** 2 - f ** 2)
            beta[i] = math.atan2(p.rear_coupler, rr[i]) + math.atan2(f, r)
    return SteadyCircle(r_front=rp, r_rear=rr, phi=phi, beta=beta)


def max_curvature(phi_max: float, params: Sequence[RobotParams], hi: float = 100.0) -> float:
    """The largest curvature [1/m] of the head's path whose steady circle keeps every joint
    within ``phi_max`` [rad] (bisection on :func:`steady_circle`)."""
    def worst(kappa: float) -> float:
        return float(np.max(np.abs(steady_circle(1.0 / kappa, params).phi)))

    lo = 1e-6
    if worst(hi) <= phi_max:
        return hi
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if worst(mid) <= phi_max:
            lo = mid
        else:
            hi = mid
    return lo


class Infeasible(ValueError):
    """A chain command that no motion without slip can follow; the message says why."""


def rigid_slip(speed: float, curvature: float, params: Sequence[RobotParams]) -> float:
    """[m/s] The least lateral slip a chain of rigid docks (every follower's front body fixed
    to its leader's rear body) needs to turn its head's P on ``curvature`` at ``speed``: a
    rigid dock is one body with two parallel axles, the leader's rear and the follower's front,
    ``rear_coupler + front_coupler`` apart; turning at ψ̇ = v κ about any point, one of them
    slides across at no less than half that distance times ψ̇."""
    if len(params) < 2:
        return 0.0
    d = max(a.rear_coupler + b.front_coupler for a, b in zip(params, params[1:], strict=False))
    return 0.5 * d * abs(speed * curvature)


def check_drive(speed: float, curvatures: Sequence[float], params: Sequence[RobotParams]
                ) -> None:
    """Infeasible unless the chain can follow a path of these ``curvatures`` at ``speed``
    without slip: forward (in reverse the coupler angles diverge), within every joint limit on
    the steady circle of the sharpest curvature (:func:`max_curvature`), and — rigid docks —
    without turning at all (:func:`rigid_slip`)."""
    if not speed > 0:
        raise Infeasible(f"speed {speed:g} m/s: a chain drives forward only (in reverse its "
                         "coupler angles diverge)")
    sharpest = max((abs(k) for k in curvatures), default=0.0)
    if any(p.coupling == "rigid" for p in params) and sharpest > 0:
        raise Infeasible(f"curvature {sharpest:g} 1/m: a chain of rigid docks cannot turn; "
                         f"it would need {rigid_slip(speed, sharpest, params):.3g} m/s of "
                         f"lateral slip at its couplings (coupling: pin turns)")
    limits = [p.limits.phi_max for p in params if p.limits.phi_max is not None]
    if limits:
        kmax = max_curvature(min(limits), params)
        if sharpest > kmax:
            raise Infeasible(f"curvature {sharpest:g} 1/m is beyond the {kmax:.3g} 1/m this "
                             f"chain can follow without slip at its "
                             f"{math.degrees(min(limits)):g} deg joint limit")
