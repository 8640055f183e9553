"""Eqs 1–8, the polar transform and the geometry of one module (paper §3, DESIGN §1–2)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from artpark_core.kinematics import (
    compose,
    docking_target,
    f,
    f_polar,
    from_polar,
    front_coupler,
    joint,
    rear_coupler,
    rear_frame,
    relative,
    to_polar,
    unwrap_to,
    wrap,
)
from artpark_core.plant import _rhs, clip_command, rk4_step, rk4_steps
from artpark_core.robot import Limits, RobotParams

L1, L2 = 0.1, 0.12
angles = st.floats(-3 * np.pi, 3 * np.pi, allow_nan=False)
coords = st.floats(-5, 5, allow_nan=False)


def _inputs(t: float) -> np.ndarray:
    """A smooth open-loop input that turns, reverses and folds the joint."""
    return np.array([0.2 * np.cos(0.3 * t) + 0.05, 0.4 * np.sin(0.7 * t)])


def test_polar_integration_matches_cartesian_over_20s() -> None:
    """Eqs 5–8 integrated in polar coordinates = eqs 1–4 integrated, then transformed, to 1e-6."""
    for q0 in ([-3.0, 1.0, 0.3, 0.1], [-2.0, -2.5, 2.0, -0.4], [4.0, 3.0, -1.0, 0.0]):
        q0 = np.array(q0)
        t_eval = np.linspace(0, 20, 401)
        kw = {"method": "DOP853", "rtol": 1e-11, "atol": 1e-12, "t_eval": t_eval}
        cart = solve_ivp(lambda t, q: f(q, _inputs(t), L1, L2), (0, 20), q0, **kw)
        p0 = to_polar(q0)
        pol = solve_ivp(lambda t, p: f_polar(p, _inputs(t), L1, L2), (0, 20), p0, **kw)
        assert cart.success and pol.success
        assert np.min(pol.y[0]) > 0.5  # stays clear of the e = 0 singularity
        q_from_polar = from_polar(pol.y.T)
        err_xy = np.abs(q_from_polar[:, :2] - cart.y.T[:, :2])
        err_psi = np.abs(wrap(q_from_polar[:, 2] - cart.y.T[:, 2]))
        assert err_xy.max() < 1e-6
        assert err_psi.max() < 1e-6
        np.testing.assert_allclose(q_from_polar[:, 3], cart.y.T[:, 3], atol=1e-6)


@given(coords, coords, angles, st.floats(-1.0, 1.0), st.floats(-1, 1), st.floats(-1, 1))
def test_f_polar_is_the_chain_rule_of_f(x, y, psi, phi, v, omega) -> None:
    """d/dt to_polar(q) along eq. 1–4 equals eq. 5–8 (numerical derivative)."""
    q = np.array([x, y, psi, phi])
    if np.hypot(x, y) < 0.2:
        return
    u = np.array([v, omega])
    h = 1e-6
    p_plus = to_polar(q + h * f(q, u, L1, L2))
    p_minus = to_polar(q - h * f(q, u, L1, L2), ref=p_plus)
    numeric = (p_plus - p_minus) / (2 * h)
    np.testing.assert_allclose(numeric, f_polar(to_polar(q), u, L1, L2), atol=1e-5)


@given(st.floats(1e-3, 10), angles, angles, st.floats(-1.5, 1.5))
def test_polar_round_trip(e, theta1, theta2, phi) -> None:
    p = np.array([e, theta1, theta2, phi])
    q = from_polar(p)
    back = to_polar(q, ref=p)
    np.testing.assert_allclose(back, p, atol=1e-9 * max(1.0, e))


def test_polar_signs_of_design_note() -> None:
    """Behind the target facing it: θ1 = θ2 = 0; (5, −π/4, π, 0) is P = (−3.54, 3.54), ψ=−3π/4."""
    np.testing.assert_allclose(
        to_polar(np.array([-2.0, 0.0, 0.0, 0.0])), [2.0, 0.0, 0.0, 0.0], atol=1e-12
    )
    q = from_polar(np.array([5.0, -np.pi / 4, np.pi, 0.0]))
    np.testing.assert_allclose(q[:2], [-3.5355339, 3.5355339], atol=1e-6)
    heading_to_target = np.arctan2(-q[1], -q[0])
    assert abs(wrap(q[2] - heading_to_target)) > 3.1  # facing away from the target


@given(coords, coords, angles, st.floats(-1.0, 1.0), st.floats(-1, 1), st.floats(-1, 1))
@settings(max_examples=200)
def test_rear_axle_has_no_lateral_velocity(x, y, psi, phi, v, omega) -> None:
    """Eq. 3 is the rear axle's no-slip constraint (DESIGN §1): its lateral velocity is zero."""
    params = RobotParams(l1=L1, l2=L2)
    q = np.array([x, y, psi, phi])
    qd = f(q, np.array([v, omega]), L1, L2)
    h = 1e-6
    r_dot = (rear_frame(q + h * qd, params)[:2] - rear_frame(q - h * qd, params)[:2]) / (2 * h)
    psi_r = psi - phi
    lateral = -np.sin(psi_r) * r_dot[0] + np.cos(psi_r) * r_dot[1]
    assert abs(lateral) < 1e-6
    # and the front axle's, by eqs 1–2
    assert abs(-np.sin(psi) * qd[0] + np.cos(psi) * qd[1]) < 1e-12


@given(angles)
def test_wrap_range(a) -> None:
    w = wrap(a)
    assert -np.pi < w <= np.pi
    assert abs(np.sin(w) - np.sin(a)) < 1e-9 and abs(np.cos(w) - np.cos(a)) < 1e-9
    assert abs(unwrap_to(w, a) - a) < 1e-9


def test_wrap_maps_the_rounded_minus_pi_end_to_pi() -> None:
    """Just past π (and at −π, 3π, −3π) the mod rounds up to 2π itself; the result is π, for
    floats and arrays alike."""
    past = np.nextafter(np.pi, 4.0)
    cases = [past, -np.pi, 3 * np.pi, -3 * np.pi, np.nextafter(-np.pi, 0.0) - 2 * np.pi]
    for a in cases:
        w = wrap(float(a))
        assert -np.pi < w <= np.pi, (a, w)
    w = np.asarray(wrap(np.array(cases)))
    assert np.all((w > -np.pi) & (w <= np.pi)), w


@given(coords, coords, angles, coords, coords, angles)
def test_compose_relative_round_trip(fx, fy, fa, x, y, a) -> None:
    frame, local = np.array([fx, fy, fa]), np.array([x, y, wrap(a)])
    back = relative(frame, compose(frame, local))
    np.testing.assert_allclose(back[:2], local[:2], atol=1e-9)
    assert abs(wrap(back[2] - local[2])) < 1e-9


@given(coords, coords, angles, st.floats(-1.0, 1.0))
def test_docked_follower_meets_leader_couplers(x, y, psi, phi) -> None:
    """A follower at the docking target touches coupler to coupler, facing the rear heading."""
    params = RobotParams()
    leader = np.array([x, y, psi, phi])
    target = docking_target(leader, params, params)
    follower = np.array([*target, 0.2])
    np.testing.assert_allclose(
        front_coupler(follower, params), rear_coupler(leader, params), atol=1e-12
    )
    assert abs(wrap(target[2] - (psi - phi))) < 1e-12
    np.testing.assert_allclose(np.hypot(*(joint(leader, params) - leader[:2])), params.l1)


def test_plant_ignores_non_finite_commands() -> None:
    params = RobotParams()
    q = np.array([1.0, 2.0, 0.3, 0.1])
    np.testing.assert_array_equal(rk4_step(q, np.array([np.nan, np.inf]), 0.01, params), q)


def test_plant_respects_limits_and_joint_stop() -> None:
    params = RobotParams()  # 0.3 m/s, 1 rad/s, 60°
    q = np.zeros(4)
    for _ in range(300):
        q_next = rk4_step(q, np.array([5.0, 5.0]), 0.01, params)
        assert np.hypot(*(q_next[:2] - q[:2])) <= 0.3 * 0.01 + 1e-12
        assert abs(q_next[3] - q[3]) <= 1.0 * 0.01 + 1e-12
        q = q_next
    assert abs(q[3] - np.radians(60)) < 1e-12  # stopped at the limit, not past it


def _rk4_by_stages(q: np.ndarray, u: np.ndarray, dt: float, n: int,
                   params: RobotParams) -> np.ndarray:
    """The plant's RK4 as a textbook writes it, one :func:`_rhs` call per stage."""
    v, omega = clip_command(u, params.limits)
    phi_max, (x, y, psi, phi) = params.limits.phi_max, (float(c) for c in q)
    for _ in range(n):
        def at(s: tuple[float, ...], c: float, state=(x, y, psi, phi)) -> tuple[float, ...]:
            return _rhs(*(a + c * b for a, b in zip(state, s, strict=True)), v, omega,
                        params.l1, params.l2, phi_max)
        k1 = _rhs(x, y, psi, phi, v, omega, params.l1, params.l2, phi_max)
        k2 = at(k1, 0.5 * dt)
        k3 = at(k2, 0.5 * dt)
        k4 = at(k3, dt)
        x, y, psi, phi = (a + dt / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4
                          in zip((x, y, psi, phi), k1, k2, k3, k4, strict=True))
        if phi_max is not None:
            phi = min(max(phi, -phi_max), phi_max)
    return np.array([x, y, psi, phi])


@settings(max_examples=300, deadline=None)
@given(coords, coords, angles, st.floats(-1.2, 1.2), st.floats(-2, 2), st.floats(-3, 3),
       st.integers(1, 6), st.booleans())
def test_the_plant_steps_are_the_textbook_stages_exactly(x, y, psi, phi, v, omega, n, stop):
    params = RobotParams() if stop else RobotParams(limits=Limits(phi_max_deg=None))
    q, u = np.array([x, y, psi, phi]), np.array([v, omega])
    got = rk4_steps(q, u, 0.01, n, params)
    np.testing.assert_array_equal(got, _rk4_by_stages(q, u, 0.01, n, params))
