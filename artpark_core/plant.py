"""The plant: fixed-step RK4 integration of eqs 1–4 with actuator limits (the truth).

Limits (``RobotParams.limits``): |v| ≤ v_max and |ω| ≤ ω_max are clipped per input, as real
actuators would (a controller that wants a Lyapunov-safe saturation scales its command itself
before it gets here); the joint stops at |φ| = φ_max: pushing further gives φ̇ = 0, and then
eq. 3 sees ω = 0 too.
"""

from __future__ import annotations

import math

import numpy as np

from artpark_core.kinematics import heading_rate
from artpark_core.robot import Limits, RobotParams


def clip_command(u: np.ndarray, limits: Limits) -> tuple[float, float]:
    """Clip [v, ω] to |v| ≤ v_max, |ω| ≤ ω_max (each input on its own).

    A non-finite input (a controller's bug) becomes 0: actuators cannot do NaN, and the truth
    must never be poisoned by it.
    """
    v, omega = float(u[0]), float(u[1])
    v = v if math.isfinite(v) else 0.0
    omega = omega if math.isfinite(omega) else 0.0
    if limits.v_max is not None:
        v = min(max(v, -limits.v_max), limits.v_max)
    if limits.omega_max is not None:
        omega = min(max(omega, -limits.omega_max), limits.omega_max)
    return v, omega


def _rhs(
    x: float,
    y: float,
    psi: float,
    phi: float,
    v: float,
    omega: float,
    l1: float,
    l2: float,
    phi_max: float | None,
) -> tuple[float, float, float, float]:
    """Scalar eqs 1–4 with the joint stop (the hot path: plain floats, no arrays)."""
    if phi_max is not None and ((phi >= phi_max and omega > 0) or (phi <= -phi_max and omega < 0)):
        omega = 0.0
    return (v * math.cos(psi), v * math.sin(psi), heading_rate(phi, v, omega, l1, l2), omega)


def rk4_step(q: np.ndarray, u: np.ndarray, dt: float, params: RobotParams) -> np.ndarray:
    """One RK4 step of eqs 1–4 with the command held for ``dt``. q (4,), u (2,) → q (4,).

    The command is clipped to the limits first; the joint stops at ±φ_max.
    """
    return rk4_steps(q, u, dt, 1, params)


def rk4_steps(q: np.ndarray, u: np.ndarray, dt: float, n: int, params: RobotParams
              ) -> np.ndarray:
    """``n`` RK4 steps of ``dt`` (:func:`rk4_step`, the command clipped once and held): the
    same numbers as ``n`` calls of it, in plain floats in between. q (4,) → q (4,).

    :func:`_rhs` is written out in place (eq. 3 as :func:`~artpark_core.kinematics.heading_rate`
    has it, the joint stop as :func:`_rhs` has it; stages 2–4 in a loop), with the same
    operations in the same order — every module process runs this at every plant step, where
    the calls per stage cost more than half of its time."""
    lim = params.limits
    v, omega = clip_command(np.asarray(u, dtype=float), lim)
    phi_max = lim.phi_max
    l1, l2 = params.l1, params.l2
    x, y, psi, phi = (float(c) for c in q)
    h, s = 0.5 * dt, dt / 6.0
    cos, sin = math.cos, math.sin
    hi = math.inf if phi_max is None else phi_max
    up, down = omega > 0, omega < 0  # at the joint stop, ω acts only away from it
    later = ((h, 2.0), (h, 2.0), (dt, 1.0))  # stages 2–4: (step to them, weight)
    for _ in range(n):
        w = 0.0 if (phi >= hi and up) or (phi <= -hi and down) else omega
        p = (v * sin(phi) + l2 * w) / (l2 + l1 * cos(phi))
        sx, sy, sp, sw = v * cos(psi), v * sin(psi), p, w  # Σ weight · k, stage 1 on
        for c, weight in later:
            ps, ph = psi + c * p, phi + c * w
            w = 0.0 if (ph >= hi and up) or (ph <= -hi and down) else omega
            p = (v * sin(ph) + l2 * w) / (l2 + l1 * cos(ph))
            sx += weight * (v * cos(ps))
            sy += weight * (v * sin(ps))
            sp += weight * p
            sw += weight * w
        x, y, psi, phi = x + s * sx, y + s * sy, psi + s * sp, phi + s * sw
        if phi_max is not None:
            phi = min(max(phi, -phi_max), phi_max)
    return np.array([x, y, psi, phi])


class Plant:
    """One module's truth: its state, advanced by :func:`rk4_step`."""

    def __init__(self, params: RobotParams, q0: np.ndarray) -> None:
        self.params = params
        self.q = np.asarray(q0, dtype=float).copy()
        if self.q.shape != (4,) or not np.all(np.isfinite(self.q)):
            raise ValueError(f"state must be four finite numbers [x, y, psi, phi], got {self.q}")
        phi_max = params.limits.phi_max
        if phi_max is not None and abs(self.q[3]) > phi_max + 1e-12:
            raise ValueError(
                f"initial body angle {np.degrees(self.q[3]):.1f} deg is beyond the joint limit "
                f"{params.limits.phi_max_deg} deg"
            )

    def step(self, u: np.ndarray, dt: float, n: int = 1) -> np.ndarray:
        """Advance by ``n`` steps of dt under command u = [v, ω] (held); the new state (4,)."""
        self.q = rk4_steps(self.q, u, dt, n, self.params)
        return self.q
