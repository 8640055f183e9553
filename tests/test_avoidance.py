"""The safety filter (artpark_core.avoidance): its model against the plant, the 2-D QP, and
crafted encounters — head-on, crossing, corridor — in which every module keeps its covers apart
and, where a way exists, reaches its goal."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from artpark_core.avoidance import (
    DEFAULT_MARGIN,
    Avoider,
    barrier_constraints,
    box_redundant,
    box_rows,
    cover,
    cover_centres,
    cover_jacobians,
    reach,
    solve_qp2,
)
from artpark_core.contact import contacts
from artpark_core.kinematics import f
from artpark_core.plant import Plant
from artpark_core.robot import RobotParams

P = RobotParams()
PERIOD = 0.05


def test_cover_contains_the_bodies() -> None:
    from artpark_core.kinematics import outlines

    rng = np.random.default_rng(3)
    for _ in range(50):
        q = np.array([*rng.uniform(-1, 1, 2), *rng.uniform(-np.pi, np.pi, 1),
                      rng.uniform(-1, 1)])
        centres = cover_centres(q, P)
        r = cover(P)[2]
        for body, corners in enumerate(outlines(q, P)):
            d = np.hypot(*(corners - centres[body]).T)
            assert np.all(d <= r + 1e-12)


@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-np.pi, np.pi), st.floats(-1.0, 1.0),
       st.floats(-0.3, 0.3), st.floats(-1, 1))
@settings(max_examples=60, deadline=None)
def test_jacobian_matches_finite_differences(x: float, y: float, psi: float, phi: float,
                                             v: float, omega: float) -> None:
    q = np.array([x, y, psi, phi])
    u = np.array([v, omega])
    eps = 1e-6
    qdot = f(q, u, P.l1, P.l2)
    numeric = (cover_centres(q + eps * qdot, P) - cover_centres(q - eps * qdot, P)) / (2 * eps)
    analytic = cover_jacobians(q, P) @ u
    assert np.allclose(numeric, analytic, atol=1e-7)


def test_qp_returns_nominal_when_feasible_and_projects_otherwise() -> None:
    a = np.array([[1.0, 0.0]])
    z, viol = solve_qp2(np.array([0.5, 0.2]), a, np.array([0.0]))
    assert np.allclose(z, [0.5, 0.2]) and viol == 0
    z, viol = solve_qp2(np.array([-0.5, 0.2]), a, np.array([0.0]))
    assert np.allclose(z, [0.0, 0.2]) and viol == 0


@given(st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 0)), min_size=1,
                max_size=6), st.floats(-2, 2), st.floats(-2, 2))
@settings(max_examples=80, deadline=None)
def test_qp_is_optimal_against_a_grid(rows: list[tuple[float, float, float]], zx: float,
                                      zy: float) -> None:
    """b ≤ 0, so z = 0 is feasible: the QP's answer is feasible and no grid point that is
    feasible is closer to the nominal."""
    a = np.array([[r[0], r[1]] for r in rows])
    b = np.array([r[2] for r in rows])
    z_nom = np.array([zx, zy])
    z, viol = solve_qp2(z_nom, a, b)
    assert viol <= 1e-9
    assert np.all(a @ z >= b - 1e-9)
    g = np.stack(np.meshgrid(np.linspace(-3, 3, 121), np.linspace(-3, 3, 121)), -1).reshape(-1, 2)
    feas = np.all(g @ a.T >= b[None, :], axis=1)
    best_grid = np.min(np.sum((g[feas] - z_nom) ** 2, axis=1))
    assert np.sum((z - z_nom) ** 2) <= best_grid + 1e-9


def test_zero_command_always_satisfies_the_barrier_while_apart() -> None:
    q = np.array([0.0, 0.0, 0.0, 0.0])
    other = np.array([[0.5, 0.0, math.pi, 0.0]])
    a, b, h, _ = barrier_constraints(q, P, other, [P])
    assert len(a) and np.all(h > 0) and np.all(b < 0)  # u = 0 gives 0 ≥ b


def go_to(q: np.ndarray, goal: np.ndarray, params: RobotParams = P) -> np.ndarray:
    """A plain go-to-point law (the test's nominal controller): full speed ahead, steer the
    body angle toward the goal's bearing."""
    d = goal - q[:2]
    dist = math.hypot(*d)
    err = math.atan2(d[1], d[0]) - q[2]
    err = math.atan2(math.sin(err), math.cos(err))
    v = min(0.3, 1.0 * dist) * max(math.cos(err), 0.3) if dist > 0.02 else 0.0
    phi_des = float(np.clip(2.0 * err, -1.0, 1.0))  # eq. 3: v > 0 and φ > 0 turn ψ up
    return np.array([v, 3.0 * (phi_des - q[3])])


def run(starts: list[np.ndarray], goals: list[np.ndarray], seconds: float,
        filtered: bool = True) -> tuple[list[np.ndarray], float, int]:
    """Each module drives to its goal, through its own Avoider (ranks = list order); →
    (final states, smallest body clearance seen (< 0: overlap), contacts counted)."""
    plants = [Plant(P, s.copy()) for s in starts]
    avoiders = [Avoider(P, PERIOD, rank=i) for i in range(len(starts))]
    n_contacts = 0
    min_clear = math.inf
    for _ in range(int(seconds / PERIOD)):
        qs = np.array([p.q for p in plants])
        cmds = []
        for i, (pl, av) in enumerate(zip(plants, avoiders, strict=True)):
            u = go_to(pl.q, goals[i])
            if filtered:
                others = np.delete(qs, i, axis=0)
                ranks = [j for j in range(len(plants)) if j != i]
                u = av.command(pl.q, u, others, [P] * len(others), ranks).u
            cmds.append(u)
        for pl, u in zip(plants, cmds, strict=True):
            for _ in range(5):
                pl.step(u, PERIOD / 5)
        qs = np.array([p.q for p in plants])
        n_contacts += len(contacts(qs, [P] * len(qs)))
        c = cover_centres(qs, P)
        for i in range(len(qs)):
            for j in range(i + 1, len(qs)):
                d = np.hypot(*(c[i][:, None] - c[j][None]).transpose(2, 0, 1)).min()
                min_clear = min(min_clear, d - 2 * cover(P)[2])
    return [p.q for p in plants], min_clear, n_contacts


def reached(q: np.ndarray, goal: np.ndarray, tol: float = 0.1) -> bool:
    return math.hypot(*(q[:2] - goal)) < tol


def test_head_on_without_filter_collides() -> None:
    """The encounter is a real one: unfiltered, the two drive into each other."""
    starts = [np.array([0.0, 0.0, 0.0, 0.0]), np.array([2.0, 0.01, math.pi, 0.0])]
    goals = [np.array([2.0, 0.0]), np.array([0.0, 0.0])]
    _, clear, n = run(starts, goals, 10.0, filtered=False)
    assert n > 0 and clear < 0


def test_head_on_is_resolved_by_priority() -> None:
    starts = [np.array([0.0, 0.0, 0.0, 0.0]), np.array([2.0, 0.01, math.pi, 0.0])]
    goals = [np.array([2.0, 0.0]), np.array([0.0, 0.0])]
    final, clear, n = run(starts, goals, 90.0)
    assert n == 0 and clear > 0
    assert reached(final[0], goals[0]) and reached(final[1], goals[1])


def test_crossing_keeps_clear_and_both_arrive() -> None:
    starts = [np.array([-1.5, 0.0, 0.0, 0.0]), np.array([0.0, -1.5, math.pi / 2, 0.0])]
    goals = [np.array([1.5, 0.0]), np.array([0.0, 1.5])]
    _, clear_free, n_free = run(starts, goals, 15.0, filtered=False)
    assert n_free > 0  # unfiltered they meet in the middle
    final, clear, n = run(starts, goals, 30.0)
    assert n == 0 and clear > 0
    assert all(reached(q, g) for q, g in zip(final, goals, strict=True))


def test_corridor_past_a_standing_module() -> None:
    """A module standing on the straight line to the goal is driven around, not through."""
    starts = [np.array([-1.5, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, math.pi / 2, 0.0])]
    goals = [np.array([1.5, 0.0]), np.array([0.0, 0.0])]
    final, clear, n = run(starts, goals, 40.0)
    assert n == 0 and clear > 0
    assert reached(final[0], goals[0])


@pytest.mark.parametrize("limits_v", [0.3])
def test_filtered_command_stays_within_limits(limits_v: float) -> None:
    av = Avoider(P, PERIOD)
    q = np.array([0.0, 0.0, 0.0, 0.0])
    other = np.array([[0.45, 0.0, math.pi, 0.0]])
    for u_nom in ([0.3, 1.0], [-0.3, -1.0], [0.0, 0.0], [0.3, 0.0]):
        out = av.command(q, np.array(u_nom), other, [P], [0])
        assert abs(out.u[0]) <= limits_v + 1e-12 and abs(out.u[1]) <= 1.0 + 1e-12
    near = np.array([[0.25, 0.0, math.pi, 0.0]])  # covers 0.10 m apart beyond the margin
    out = av.command(q, np.array([0.3, 0.0]), near, [P], [0])
    assert out.active and 0 <= out.u[0] < 0.3


def test_the_coupling_with_the_leader_is_exempt_but_not_its_front_body() -> None:
    """A follower 2 cm short of its docking pose may close in on its leader's rear body (the
    coupling); a module beside the leader's front body may not drive into it."""
    from artpark_core.kinematics import docking_target

    leader = np.array([0.0, 0.0, 0.0, 0.0])
    target = docking_target(leader, P, P)
    follower = np.array([target[0] - 0.02, target[1], target[2], 0.0])
    av = Avoider(P, PERIOD)
    blocked = av.command(follower, np.array([0.1, 0.0]), leader[None], [P], [0])
    assert blocked.u[0] < 0.1
    free = av.command(follower, np.array([0.1, 0.0]), leader[None], [P], [0], partner=0)
    assert free.u[0] == pytest.approx(0.1)
    beside = np.array([-0.03, -0.2, math.pi / 2, 0.0])  # facing the leader's front body
    hit = av.command(beside, np.array([0.3, 0.0]), leader[None], [P], [0], partner=0)
    assert hit.u[0] < 0.3


def test_a_row_too_small_to_project_on_is_left_out_without_a_warning() -> None:
    """A row of norm 1e-160 projects the nominal command to infinity (NaN across): that
    candidate is dropped before the rows are tested — no RuntimeWarning — and the answer is
    that of the other row alone."""
    import warnings

    z_nom = np.array([0.5, 0.2])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        z, viol = solve_qp2(z_nom, np.array([[1e-160, 0.0], [0.0, 1.0]]), np.array([-1.0, 0.5]))
    assert viol == 0.0 and z == pytest.approx([0.5, 0.5])


@given(st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-3, 0.3)), min_size=1,
                max_size=8), st.floats(-2, 2), st.floats(-2, 2))
@settings(max_examples=120, deadline=None)
def test_rows_the_box_satisfies_change_nothing(rows: list[tuple[float, float, float]],
                                               zx: float, zy: float) -> None:
    """Within the limits' box, dropping the rows every point of the box satisfies leaves the
    QP's answer as it was (whenever that answer is feasible)."""
    a = np.array([[r[0], r[1]] for r in rows])
    b = np.array([r[2] for r in rows])
    box_a, box_b = box_rows(np.array([True, True]))
    z_nom = np.array([zx, zy])
    full, viol = solve_qp2(z_nom, np.vstack([a, box_a]), np.concatenate([b, box_b]))
    drop = box_redundant(a, b, np.array([True, True]))
    corners = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)
    assert np.all(corners[:, None, :] @ a[drop].T[None] >= b[drop] - 1e-12)  # box: satisfied
    kept, _ = solve_qp2(z_nom, np.vstack([a[~drop], box_a]), np.concatenate([b[~drop], box_b]))
    if viol <= 1e-9:
        assert np.allclose(kept, full, atol=1e-9)
    assert not box_redundant(a, b, np.array([True, False])).any()  # one axis free: keep all


pose = st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-np.pi, np.pi),
                 st.floats(-1.0, 1.0))


@settings(max_examples=200, deadline=None)
@given(pose, st.lists(pose, min_size=1, max_size=6), st.floats(0.0, 0.5))
def test_far_neighbours_change_no_row_and_the_reach_bounds_the_covers(
        q: tuple[float, ...], near: list[tuple[float, ...]], active: float) -> None:
    params = RobotParams()
    own = np.array(q)
    centres = cover_centres(own, params)
    assert np.all(np.hypot(*(centres - own[:2]).T) + cover(params)[2] <= reach(params) + 1e-12)
    others = np.array(near)
    # neighbours just beyond every circle's reach, placed between the near ones
    far_at = 2 * reach(params) + DEFAULT_MARGIN + active + 1e-6
    far = np.array([[q[0] + far_at * math.cos(a), q[1] + far_at * math.sin(a), a, 0.0]
                    for a in (0.3, 2.0, -1.9)])
    parts = [(far[:1], False), (others[:2], True), (far[1:], False), (others[2:], True)]
    mixed = np.vstack([p for p, _ in parts])
    keep = np.flatnonzero(np.concatenate([np.full(len(p), n) for p, n in parts]))
    a0, b0, h0, k0 = barrier_constraints(own, params, others, [params] * len(others),
                                         active_range=active)
    a1, b1, h1, k1 = barrier_constraints(own, params, mixed, [params] * len(mixed),
                                         active_range=active)
    np.testing.assert_array_equal(a1, a0)
    np.testing.assert_array_equal(b1, b0)
    np.testing.assert_array_equal(h1, h0)
    np.testing.assert_array_equal(keep[k0], k1)  # the owners, as indices of ``mixed``
