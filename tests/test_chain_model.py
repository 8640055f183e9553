"""The chain that drives as one robot (artpark_core.chain_model): no axle slips, the couplers
stay together, the steady circle and the largest curvature as worked out on paper."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from artpark_core import chain_model as cm
from artpark_core.kinematics import f, front_coupler, rear_coupler, rear_frame
from artpark_core.robot import Limits, RobotParams

P = RobotParams(limits=Limits.none())
CHAIN4 = [P] * 4


def circle(kappa: float):
    return lambda s: kappa


def s_curve(kappa: float, length: float = 3.0):
    """Curvature +κ then −κ, smoothly (a sine over ``length`` metres of path)."""
    return lambda s: kappa * math.sin(2 * math.pi * s / length)


def lateral_velocities(z: np.ndarray, u_head, params) -> np.ndarray:
    """Every axle's velocity across its own body [m/s] (front axles, then rear axles), from the
    chain geometry moved along ż (a central difference in z: exact to ~1e-10)."""
    dz = cm.zdot(z, u_head, params)
    h = 1e-6
    qa, qb = cm.poses(z + h * dz, params), cm.poses(z - h * dz, params)
    q = cm.poses(z, params)
    out = []
    for i, p in enumerate(params):
        vp = (qa[i, :2] - qb[i, :2]) / (2 * h)
        n = np.array([-math.sin(q[i, 2]), math.cos(q[i, 2])])
        out.append(float(n @ vp))
        ra, rb = rear_frame(qa[i], p), rear_frame(qb[i], p)
        vr = (ra[:2] - rb[:2]) / (2 * h)
        psr = q[i, 2] - q[i, 3]
        out.append(float(np.array([-math.sin(psr), math.cos(psr)]) @ vr))
    return np.asarray(out)


@pytest.mark.parametrize("path", ["circle", "s-curve"])
def test_no_axle_slips_on_a_circle_and_an_s_curve(path):
    kappa = 2.0
    curv = circle(kappa) if path == "circle" else s_curve(kappa)
    t, zs = cm.drive(np.zeros(cm.state_size(4)), 0.1, curv, 40.0, 0.01, CHAIN4)
    worst = 0.0
    for k in range(0, len(zs), 50):
        u = cm.head_command(0.1, curv(0.1 * t[k]), float(zs[k, 3]), P)
        worst = max(worst, float(np.max(np.abs(lateral_velocities(zs[k], u, CHAIN4)))))
    assert worst < 1e-8


def stacked_rates(q: np.ndarray, speed: float, kappa: float, params) -> np.ndarray:
    """Each module's own plant (eqs 1–4) driven by the command the recursion gives from the
    modules' states as they are (joints and coupler angles measured on them): what the
    distributed chain does."""
    z = cm.from_poses(q)
    _, phi, beta = cm.split_state(z, len(params))
    u0 = cm.head_command(speed, kappa, float(phi[0]), params[0])
    m = cm.motion(phi, beta, u0, params)
    return np.array([f(q[i], m.u[i], p.l1, p.l2) for i, p in enumerate(params)])


@pytest.mark.parametrize("path", ["circle", "s-curve"])
def test_modules_integrated_each_on_its_own_stay_coupled(path):
    kappa = 2.0
    curv = circle(kappa) if path == "circle" else s_curve(kappa)
    q = cm.poses(np.zeros(cm.state_size(4)), CHAIN4)
    dt, speed, worst = 0.01, 0.1, 0.0
    for k in range(4000):
        c = curv(speed * k * dt)
        k1 = stacked_rates(q, speed, c, CHAIN4)
        k2 = stacked_rates(q + dt / 2 * k1, speed, c, CHAIN4)
        k3 = stacked_rates(q + dt / 2 * k2, speed, c, CHAIN4)
        k4 = stacked_rates(q + dt * k3, speed, c, CHAIN4)
        q = q + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        for i in range(3):
            gap = np.hypot(*(front_coupler(q[i + 1], P) - rear_coupler(q[i], P)))
            worst = max(worst, float(gap))
    assert worst < 1e-6
    assert abs(q[0, 2]) > 1.0  # it did turn


def test_the_steady_circle_as_worked_out_on_paper():
    sc = cm.steady_circle(0.5, CHAIN4)
    assert np.degrees(sc.phi) == pytest.approx([22.62] * 4, abs=0.05)
    assert np.degrees(sc.phi[0]) == pytest.approx(
        math.degrees(math.atan(0.1 / 0.5) + math.atan(0.1 / 0.5)), abs=1e-9)
    assert np.degrees(sc.beta) == pytest.approx([11.42] * 3, abs=0.05)
    assert abs(sc.off_tracking) < 1e-3
    uneven = cm.steady_circle(0.5, [RobotParams(l1=0.12, l2=0.08)] * 4)
    assert uneven.off_tracking == pytest.approx(0.0309, abs=1e-3)  # outward


@pytest.mark.parametrize("l1, l2", [(0.1, 0.1), (0.12, 0.08)])
def test_driving_a_circle_from_straight_settles_on_the_steady_circle(l1, l2):
    p = RobotParams(l1=l1, l2=l2, limits=Limits.none())
    chain = [p] * 4
    _, zs = cm.drive(np.zeros(cm.state_size(4)), 0.1, circle(2.0), 60.0, 0.01, chain)
    sc = cm.steady_circle(0.5, chain)
    _, phi, beta = cm.split_state(zs[-1], 4)
    assert np.degrees(phi) == pytest.approx(np.degrees(sc.phi), abs=0.05)
    assert np.degrees(beta) == pytest.approx(np.degrees(sc.beta), abs=0.05)
    # the last rear axle's distance from the circle's centre: the off-tracking, within 1 mm
    q = cm.poses(zs[-1], chain)
    centre = q[0, :2] + 0.5 * np.array([-math.sin(q[0, 2]), math.cos(q[0, 2])])
    last = rear_frame(q[-1], p)[:2]
    assert np.hypot(*(last - centre)) - 0.5 == pytest.approx(sc.off_tracking, abs=1e-3)


def test_the_largest_curvature_at_a_45_degree_joint_limit():
    kmax = cm.max_curvature(math.radians(45.0), CHAIN4)
    assert kmax == pytest.approx(4.14, abs=0.02)
    worst = {}
    for scale in (0.95, 1.1):
        _, zs = cm.drive(np.zeros(cm.state_size(4)), 0.1, s_curve(scale * kmax), 60.0, 0.01,
                         CHAIN4)
        worst[scale] = math.degrees(float(np.max(np.abs(zs[:, 3:7]))))
    assert worst[0.95] <= 45.0 < worst[1.1]


def test_forward_the_coupler_angles_settle_in_reverse_they_grow():
    z0 = np.zeros(cm.state_size(3))
    z0[3 + 3:] = math.radians(5.0)  # both couplers 5 degrees off
    chain = [P] * 3
    _, fwd = cm.drive(z0, 0.1, circle(0.0), 10.0, 0.01, chain)
    _, back = cm.drive(z0, -0.1, circle(0.0), 3.0, 0.01, chain)
    assert np.max(np.abs(fwd[-1, 6:])) < math.radians(0.5)
    assert np.max(np.abs(back[-1, 6:])) > math.radians(10.0)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9))
def test_poses_and_the_chain_state_round_trip(values):
    z = np.array([0.3, -0.2, 1.0, *values[:4], *values[4:7]]) * 1.0
    z = z[:cm.state_size(4)]
    q = cm.poses(z, CHAIN4)
    assert np.allclose(cm.from_poses(q), z, atol=1e-12)
    for i in range(3):  # the couplers meet
        assert np.hypot(*(front_coupler(q[i + 1], P) - rear_coupler(q[i], P))) < 1e-12

