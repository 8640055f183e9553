"""Bearing-only positioning (paper §5, eqs 20–27; DESIGN.md §4): bearings, ToTal, paper form.

Geometry used to pick test poses is computed here independently of artpark_core.positioning:
the circle through the three beacons (or the line, for collinear beacons) and the relative
clearance of a point from it.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from artpark_core.angles import wrap
from artpark_core.kinematics import beacons_in_target, to_polar
from artpark_core.positioning import (
    QUALITY_MIN,
    RESIDUAL_MAX,
    beacon_spacing,
    paper_angles,
    paper_eq27,
    paper_layout,
    position_error_std,
    quality,
    resect,
    resect_paper,
)
from artpark_core.robot import RobotParams
from artpark_core.sensing import bearings

DEFAULT = beacons_in_target(RobotParams(), RobotParams())
CIRCLE_MARGIN = 1e-3
"""Poses with relative clearance from the beacons' circle below this are excluded from the
exact-recovery tests (the solution's conditioning ∝ clearance; see positioning.QUALITY_MIN)."""
REL_TOL = 1e-9


# ---------------------------------------------------------------------------------------------
# independent geometry


def circumcircle(b: np.ndarray) -> tuple[np.ndarray, float] | None:
    """(centre, radius) of the circle through three points, None if (nearly) collinear."""
    (ax, ay), (bx, by), (cx, cy) = b
    d = 2.0 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    scale = np.max(np.abs(b - b.mean(axis=0))) ** 2
    if abs(d) < 1e-9 * scale:
        return None
    sa, sb, sc = ax**2 + ay**2, bx**2 + by**2, cx**2 + cy**2
    ux = (sa * (by - cy) + sb * (cy - ay) + sc * (ay - by)) / d
    uy = (sa * (cx - bx) + sb * (ax - cx) + sc * (bx - ax)) / d
    c = np.array([ux, uy])
    return c, float(np.hypot(*(b[0] - c)))


def clearance(xy: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Relative distance of points (N, 2) from the beacons' circle: |ρ − R|/R; for collinear
    beacons the distance to their line over max(distance to their centroid, their spacing) — the
    sine of the angle from the line, far away."""
    cc = circumcircle(b)
    if cc is None:
        u = (b[2] - b[0]) / np.hypot(*(b[2] - b[0]))
        rel = xy - b[0]
        far = np.maximum(np.hypot(*(xy - b.mean(axis=0)).T), beacon_spacing(b))
        return np.abs(rel[:, 0] * u[1] - rel[:, 1] * u[0]) / far
    c, r = cc
    return np.abs(np.hypot(xy[:, 0] - c[0], xy[:, 1] - c[1]) - r) / r


def random_poses(rng: np.random.Generator, b: np.ndarray, n: int, reach: float) -> np.ndarray:
    """n poses uniform in a square of half-width reach·L around the beacons' centroid."""
    L = beacon_spacing(b)
    xy = b.mean(axis=0) + rng.uniform(-reach * L, reach * L, size=(n, 2))
    return np.column_stack([xy, rng.uniform(-np.pi, np.pi, n)])


def errors(est: np.ndarray, truth: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position error / distance to the beacons' centroid, |heading error|) per pose."""
    dist = np.hypot(*(truth[:, :2] - b.mean(axis=0)).T)
    pos = np.hypot(*(est[:, :2] - truth[:, :2]).T)
    return pos / dist, np.abs(wrap(est[:, 2] - truth[:, 2]))


def points_on_circle(b: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    """n poses exactly (to rounding) on the circle through the beacons (or on their line)."""
    cc = circumcircle(b)
    if cc is None:
        s = rng.uniform(-3.0, 4.0, n)  # between and beyond the beacons
        xy = b[0] + s[:, None] * (b[2] - b[0])
    else:
        c, r = cc
        t = rng.uniform(-np.pi, np.pi, n)
        xy = c + r * np.column_stack([np.cos(t), np.sin(t)])
    return np.column_stack([xy, rng.uniform(-np.pi, np.pi, n)])


coord = st.floats(-1.0, 1.0, allow_nan=False, width=64)


@st.composite
def layouts(draw: st.DrawFn) -> np.ndarray:
    """Random non-degenerate beacon layouts (every triangle angle ≥ 5°)."""
    b = np.array([[draw(coord), draw(coord)] for _ in range(3)])
    sides = b[[1, 2, 0]] - b
    lengths = np.hypot(*sides.T)
    assume(np.min(lengths) > 0.05)
    for i in range(3):
        u, v = -sides[i - 1], sides[i]
        ang = np.arccos(np.clip(np.dot(u, v) / (np.hypot(*u) * np.hypot(*v)), -1, 1))
        assume(ang > np.radians(5))
    return b


# ---------------------------------------------------------------------------------------------
# bearings


def test_bearing_signs_and_range() -> None:
    b = np.array([[0.0, 1.0], [0.0, -1.0], [-1.0, 0.0]])  # left, right, behind
    got = bearings(np.array([0.0, 0.0, 0.0]), b)
    assert got.shape == (3,)
    np.testing.assert_allclose(got, [np.pi / 2, -np.pi / 2, np.pi], atol=1e-15)
    assert got[2] == np.pi  # behind wraps to +π, not −π
    # turning the robot CCW by δ moves every bearing by −δ
    turned = bearings(np.array([0.0, 0.0, 0.3]), b)
    np.testing.assert_allclose(wrap(turned - got + 0.3), 0.0, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_bearings_in_half_open_interval(seed: int) -> None:
    rng = np.random.default_rng(seed)
    poses = random_poses(rng, DEFAULT, 500, 30.0)
    poses[:, 2] = rng.uniform(-20, 20, 500)  # unwrapped headings too
    got = bearings(poses, DEFAULT)
    assert got.shape == (500, 3)
    assert np.all(got > -np.pi) and np.all(got <= np.pi)
    direct = np.arctan2(DEFAULT[None, :, 1] - poses[:, 1:2], DEFAULT[None, :, 0] - poses[:, 0:1])
    np.testing.assert_allclose(wrap(got - direct + poses[:, 2:3]), 0.0, atol=1e-12)


def test_bearing_noise_needs_generator_and_has_sigma() -> None:
    pose = np.array([-1.0, 0.2, 0.1])
    with pytest.raises(ValueError, match="Generator"):
        bearings(pose, DEFAULT, sigma=0.01)
    poses = np.tile(pose, (20000, 1))
    noisy = bearings(poses, DEFAULT, sigma=0.01, rng=np.random.default_rng(7))
    resid = wrap(noisy - bearings(pose, DEFAULT))
    assert abs(np.mean(resid)) < 5 * 0.01 / np.sqrt(resid.size)
    assert np.std(resid) == pytest.approx(0.01, rel=0.03)
    again = bearings(poses, DEFAULT, sigma=0.01, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(noisy, again)  # deterministic given the seed


def test_max_range_hides_far_beacons() -> None:
    pose = np.array([0.06 - 0.5, 0.0, 0.0])  # 0.5 m behind B, A and C ≈ 0.5416 m
    got = bearings(pose, DEFAULT, max_range=0.52)
    assert np.isfinite(got[1]) and np.isnan(got[0]) and np.isnan(got[2])
    assert np.all(np.isfinite(bearings(pose, DEFAULT, max_range=0.6)))
    est, q = resect(got, DEFAULT)
    assert np.all(np.isnan(est)) and q == 0.0


def test_bad_shapes_are_rejected() -> None:
    with pytest.raises(ValueError, match="poses"):
        bearings(np.zeros(4), DEFAULT)
    with pytest.raises(ValueError, match="beacons"):
        resect(np.zeros(3), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="coincide"):
        resect(np.zeros(3), np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]]))


# ---------------------------------------------------------------------------------------------
# ToTal: exact recovery, degeneracy


def test_recovers_10000_poses_default_layout() -> None:
    rng = np.random.default_rng(2)
    poses = random_poses(rng, DEFAULT, 12000, 40.0)
    poses = poses[clearance(poses[:, :2], DEFAULT) > CIRCLE_MARGIN][:10000]
    assert len(poses) == 10000
    est, q = resect(bearings(poses, DEFAULT), DEFAULT)
    assert est.shape == (10000, 3) and q.shape == (10000,)
    assert np.all(np.isfinite(est)) and np.all(q >= QUALITY_MIN)
    rel, head = errors(est, poses, DEFAULT)
    assert rel.max() < REL_TOL and head.max() < REL_TOL
    assert np.all(est[:, 2] > -np.pi) and np.all(est[:, 2] <= np.pi)


def test_single_pose_shapes() -> None:
    pose = np.array([-0.4, 0.1, 2.0])
    est, q = resect(bearings(pose, DEFAULT), DEFAULT)
    assert est.shape == (3,) and np.ndim(q) == 0 and q > 0
    np.testing.assert_allclose(est, pose, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(b=layouts(), seed=st.integers(0, 2**32 - 1))
def test_recovers_random_poses_random_layouts(b: np.ndarray, seed: int) -> None:
    rng = np.random.default_rng(seed)
    poses = random_poses(rng, b, 600, 20.0)
    poses = poses[clearance(poses[:, :2], b) > CIRCLE_MARGIN][:400]
    est, q = resect(bearings(poses, b), b)
    assert np.all(np.isfinite(est))
    rel, head = errors(est, poses, b)
    assert rel.max() < REL_TOL and head.max() < REL_TOL
    # any beacon order: permute beacons and bearings together, same pose
    perm = rng.permutation(3)
    est2, q2 = resect(bearings(poses, b)[:, perm], b[perm])
    np.testing.assert_allclose(est2[:, :2], est[:, :2], atol=REL_TOL * 20 * beacon_spacing(b))
    np.testing.assert_allclose(q2, q, rtol=1e-9)


def test_collinear_beacons() -> None:
    """The circle is the line; far away quality falls faster (∝ sin θ (L/r)³): a wedge of
    sin θ > 0.05 around the line and 10 spacings keep every pose above the quality gate."""
    b = np.array([[0.0, -0.05], [0.02, 0.0], [0.04, 0.05]])
    rng = np.random.default_rng(3)
    poses = random_poses(rng, b, 5000, 10.0)
    poses = poses[clearance(poses[:, :2], b) > 0.05]
    est, _ = resect(bearings(poses, b), b)
    assert np.all(np.isfinite(est))
    rel, head = errors(est, poses, b)
    assert rel.max() < REL_TOL and head.max() < REL_TOL


def test_on_lines_through_two_beacons() -> None:
    """cot(α_ij) is infinite there (ToTal's special case); off the circle the pose is exact."""
    rng = np.random.default_rng(4)
    rows = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        s = rng.uniform(-30.0, 30.0, 300)  # B_i + s (B_j − B_i): beyond and between them
        rows.append(DEFAULT[i] + s[:, None] * (DEFAULT[j] - DEFAULT[i]))
    xy = np.concatenate(rows)
    xy = xy[clearance(xy, DEFAULT) > CIRCLE_MARGIN]
    poses = np.column_stack([xy, rng.uniform(-np.pi, np.pi, len(xy))])
    est, _ = resect(bearings(poses, DEFAULT), DEFAULT)
    assert np.all(np.isfinite(est))
    rel, head = errors(est, poses, DEFAULT)
    assert rel.max() < REL_TOL and head.max() < REL_TOL


@settings(max_examples=20, deadline=None)
@given(b=layouts() | st.just(DEFAULT), seed=st.integers(0, 2**32 - 1))
def test_on_the_circle_is_nan_with_low_quality(b: np.ndarray, seed: int) -> None:
    rng = np.random.default_rng(seed)
    poses = points_on_circle(b, rng, 500)
    est, q = resect(bearings(poses, b), b)
    assert np.all(np.isnan(est)) and np.all(q < QUALITY_MIN) and np.all(q >= 0)


def test_on_the_line_of_collinear_beacons_is_nan() -> None:
    b = np.array([[0.0, -0.05], [0.02, 0.0], [0.04, 0.05]])
    est, q = resect(bearings(points_on_circle(b, np.random.default_rng(5), 500), b), b)
    assert np.all(np.isnan(est)) and np.all(q < QUALITY_MIN)


def test_near_the_circle_finite_answers_are_right() -> None:
    """Never a confident wrong answer: in a band around the circle, any finite pose is right."""
    cc = circumcircle(DEFAULT)
    assert cc is not None
    c, r = cc
    rng = np.random.default_rng(6)
    n = 20000
    t = rng.uniform(-np.pi, np.pi, n)
    rho = r * (1.0 + rng.choice([-1, 1], n) * 10.0 ** rng.uniform(-12, -3, n))
    poses = np.column_stack([c + rho[:, None] * np.column_stack([np.cos(t), np.sin(t)]),
                             rng.uniform(-np.pi, np.pi, n)])
    est, q = resect(bearings(poses, DEFAULT), DEFAULT)
    ok = np.isfinite(est[:, 0])
    assert 0 < ok.sum() < n  # the band contains both
    assert np.all(q[~ok] < QUALITY_MIN)
    err = np.hypot(*(est[ok, :2] - poses[ok, :2]).T) / r
    assert err.max() < 1e-6
    assert np.abs(wrap(est[ok, 2] - poses[ok, 2])).max() < 1e-6


def large_batch(b: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    """n poses (n, 3) for layout b: a quarter each within 20 spacings, out to 2000 spacings, in
    a band around the beacons' circle (relative clearance 1e-12 … 1e-1, or the line of collinear
    beacons) and on the lines through two beacons (ToTal's infinite cotangent)."""
    k = n // 4
    near = points_on_circle(b, rng, k)
    cc = circumcircle(b)
    if cc is None:  # off the line, along its normal
        u = (b[2] - b[0]) / np.hypot(*(b[2] - b[0]))
        off = beacon_spacing(b) * rng.choice([-1, 1], k) * 10.0 ** rng.uniform(-12, -1, k)
        near[:, :2] += off[:, None] * np.array([-u[1], u[0]])
    else:
        c, r = cc
        rel = 1.0 + rng.choice([-1, 1], k) * 10.0 ** rng.uniform(-12, -1, k)
        near[:, :2] = c + (near[:, :2] - c) * rel[:, None]
    i = rng.integers(3, size=k)
    s = rng.uniform(-30.0, 30.0, k)
    line = b[i] + s[:, None] * (b[(i + 1) % 3] - b[i])
    lines = np.column_stack([line, rng.uniform(-np.pi, np.pi, k)])
    return np.concatenate([random_poses(rng, b, k, 20.0), random_poses(rng, b, n - 3 * k, 2000.0),
                           near, lines])


@pytest.mark.parametrize("b", [DEFAULT, np.array([[0.0, -0.05], [0.02, 0.0], [0.04, 0.05]]),
                               np.array([[0.3, -0.7], [-0.55, 0.1], [0.8, 0.45]])])
def test_vector_path_equals_scalar_path_on_a_large_batch(b: np.ndarray) -> None:
    """One call on 20,000 poses (noise-free and σ = 1 mrad; far out, near and on the circle, on
    the lines through two beacons) answers each as the per-pose scalar path does: the same NaN
    pattern; pose and quality to rounding, where rounding (a bearing off by ~1e-16 rad) moves the
    pose by up to 1e-15·L/quality (position_gain) near the circle. Its finite poses reproduce
    their bearings, carry quality() of their position and are right when noise-free and off the
    circle."""
    rng = np.random.default_rng(11)
    poses = large_batch(b, rng, 10000)
    br = np.concatenate([bearings(poses, b), bearings(poses, b, 1e-3, rng)])
    est, q = resect(br, b)
    one = [resect(row, b) for row in br]
    est1, q1 = np.array([p for p, _ in one]), np.array([x for _, x in one])
    np.testing.assert_array_equal(np.isnan(est), np.isnan(est1))
    np.testing.assert_array_equal(q == 0.0, q1 == 0.0)
    ok = np.isfinite(est[:, 0])
    assert 0.4 < ok.mean() < 0.9  # both answers, and all kinds of pose, are exercised
    L, qo = beacon_spacing(b), q[ok]
    scale = np.maximum(L, np.hypot(*est1[ok, :2].T))
    assert np.all(np.hypot(*(est[ok, :2] - est1[ok, :2]).T) <= 1e-12 * scale + 1e-15 * L / qo)
    assert np.all(np.abs(wrap(est[ok, 2] - est1[ok, 2])) <= 1e-12 + 1e-15 / qo)
    good = qo >= 1e-2  # well conditioned: rounding is not amplified
    assert good.sum() > 100
    np.testing.assert_allclose(qo[good], q1[ok][good], rtol=1e-9, atol=0)
    np.testing.assert_allclose(qo, quality(est[ok, :2], b), rtol=1e-9)
    assert np.all(q[~ok] < QUALITY_MIN) and np.all(qo >= QUALITY_MIN)
    assert np.all((est[ok, 2] > -np.pi) & (est[ok, 2] <= np.pi))
    assert np.all(np.abs(wrap(bearings(est[ok], b) - br[ok])) <= RESIDUAL_MAX)
    exact = ok[: len(poses)] & (clearance(poses[:, :2], b) > CIRCLE_MARGIN)
    rel, head = errors(est[: len(poses)][exact], poses[exact], b)
    assert rel.max() < REL_TOL and head.max() < REL_TOL


def test_heading_where_beacon_b_lies_along_an_axis() -> None:
    """Poses due east, west, north and south of beacon B: there the direction B − P, from which
    the vector path takes the heading, has a component of ±0 or of a rounding's size with either
    sign, and the direction west of B is ±π. Every heading is right, within (−π, π], for headings
    all round the circle."""
    bx, by = DEFAULT[1]
    s = np.geomspace(0.3, 20.0, 40)
    xy = np.concatenate([np.column_stack([bx + sgn * s, np.full_like(s, by)]) for sgn in (1, -1)]
                        + [np.column_stack([np.full_like(s, bx), by + sgn * s]) for sgn in (1, -1)])
    xy = xy[clearance(xy, DEFAULT) > CIRCLE_MARGIN]
    psi = np.linspace(-np.pi, np.pi, 13)
    poses = np.column_stack([np.repeat(xy, len(psi), axis=0), np.tile(psi, len(xy))])
    est, _ = resect(bearings(poses, DEFAULT), DEFAULT)
    assert np.all(np.isfinite(est))
    rel, head = errors(est, poses, DEFAULT)
    assert rel.max() < REL_TOL and head.max() < REL_TOL
    assert np.all((est[:, 2] > -np.pi) & (est[:, 2] <= np.pi))


def test_nan_bearings_give_nan() -> None:
    br = bearings(np.array([[-1.0, 0.0, 0.0], [-2.0, 0.5, 1.0]]), DEFAULT)
    br[1, 2] = np.nan
    est, q = resect(br, DEFAULT)
    assert np.all(np.isfinite(est[0])) and np.all(np.isnan(est[1]))
    assert q[1] == 0.0 and q[0] > 0.0


# ---------------------------------------------------------------------------------------------
# the paper's closed form (eqs 20–27)

PAPER_FORM = DEFAULT - np.array([DEFAULT[1, 0], 0.0])  # default layout shifted: B = (0, 0)


def test_paper_layout_constants() -> None:
    lay = paper_layout(PAPER_FORM)
    assert lay["h"] == 0.0
    assert lay["a"] == pytest.approx(np.hypot(0.04, 0.05))
    assert lay["b"] == pytest.approx(np.hypot(0.04, 0.05))
    assert lay["phi"] == pytest.approx(np.arctan2(0.05, -0.04))  # direction C → B
    interior = 2 * np.arctan2(0.05, 0.04)  # ∠ABC
    assert lay["zeta3"] == pytest.approx(np.pi - interior)  # exterior angle at B
    with pytest.raises(ValueError, match=r"\(0, h\)"):
        paper_layout(DEFAULT)  # B = (0.06, 0) is not on the y axis
    with pytest.raises(ValueError, match=r"\(0, h\)"):
        resect_paper(np.zeros(3), DEFAULT)


def test_paper_angles_satisfy_the_law_of_sines() -> None:
    """α, β as derived satisfy eqs 23–24 with ζ1 the angle at B between BO and BC."""
    lay = paper_layout(PAPER_FORM)
    rng = np.random.default_rng(8)
    poses = random_poses(rng, PAPER_FORM, 2000, 20.0)
    poses = poses[poses[:, 0] < -0.01]  # behind the beacons, as on the approach
    alpha, beta, gamma = paper_angles(bearings(poses, PAPER_FORM))
    pa, pb, pc = PAPER_FORM
    to_b = pb - poses[:, :2]
    d = np.hypot(*to_b.T)
    zeta1 = wrap(np.arctan2(to_b[:, 1], to_b[:, 0]) - lay["phi"])
    np.testing.assert_allclose(lay["a"] / np.sin(alpha), d / np.sin(zeta1 + lay["zeta3"] - alpha),
                               rtol=1e-9)
    np.testing.assert_allclose(lay["b"] / np.sin(beta), d / np.sin(beta + zeta1), rtol=1e-9)
    # eq. 22: θr = φ + ζ1 − γ is the heading
    np.testing.assert_allclose(wrap(lay["phi"] + zeta1 - gamma - poses[:, 2]), 0.0, atol=1e-12)


def _compare_paper_general(b: np.ndarray, poses: np.ndarray) -> None:
    br = bearings(poses, b)
    gen, qg = resect(br, b)
    pap, qp = resect_paper(br, b)
    both = np.isfinite(gen[:, 0]) & np.isfinite(pap[:, 0])
    assert both.mean() > 0.99
    np.testing.assert_allclose(pap[both, :2], gen[both, :2],
                               atol=REL_TOL * 20 * beacon_spacing(b))
    np.testing.assert_allclose(wrap(pap[both, 2] - gen[both, 2]), 0.0, atol=REL_TOL)
    np.testing.assert_allclose(qp[both], qg[both], rtol=1e-6)
    rel, _ = errors(pap[both], poses[both], b)
    assert rel.max() < REL_TOL


def test_paper_form_equals_general_default_shape() -> None:
    rng = np.random.default_rng(9)
    poses = random_poses(rng, PAPER_FORM, 12000, 40.0)
    poses = poses[clearance(poses[:, :2], PAPER_FORM) > CIRCLE_MARGIN][:10000]
    _compare_paper_general(PAPER_FORM, poses)


@settings(max_examples=20, deadline=None)
@given(b=layouts(), seed=st.integers(0, 2**32 - 1))
def test_paper_form_equals_general_random_paper_layouts(b: np.ndarray, seed: int) -> None:
    b = b - np.array([b[1, 0], 0.0])  # put B on the y axis: the paper's form
    rng = np.random.default_rng(seed)
    poses = random_poses(rng, b, 600, 20.0)
    poses = poses[clearance(poses[:, :2], b) > CIRCLE_MARGIN][:400]
    _compare_paper_general(b, poses)


def test_paper_eq27_versus_design_polar() -> None:
    poses = np.array([[-3.0, 1.0, 0.2], [-1.0, -2.0, -0.5], [2.0, 1.0, 0.1]])
    e, th1, th2 = paper_eq27(poses)
    ours = np.array([to_polar(np.append(p, 0.0)) for p in poses])
    np.testing.assert_allclose(e, ours[:, 0])
    # behind the target (x < 0) eq. 27 and DESIGN §2 agree; ahead they differ by π
    np.testing.assert_allclose(th1[:2], ours[:2, 1], atol=1e-12)
    np.testing.assert_allclose(th2[:2], wrap(ours[:2, 2]), atol=1e-12)
    assert abs(abs(wrap(th1[2] - ours[2, 1])) - np.pi) < 1e-12


# ---------------------------------------------------------------------------------------------
# noise


def test_noise_error_grows_with_distance_squared() -> None:
    """σ = 1 mrad, 4000 noisy resections at each distance behind the beacons (seeded)."""
    rng = np.random.default_rng(10)
    sigma, n = 1e-3, 4000
    medians, predicted = [], []
    for r in (0.2, 0.6, 1.8):
        ang = rng.uniform(-np.pi / 3, np.pi / 3, n)
        xy = DEFAULT.mean(axis=0) - r * np.column_stack([np.cos(ang), np.sin(ang)])
        poses = np.column_stack([xy, rng.uniform(-np.pi, np.pi, n)])
        est, q = resect(bearings(poses, DEFAULT, sigma, rng), DEFAULT)
        assert np.all(np.isfinite(est))
        err = np.hypot(*(est[:, :2] - poses[:, :2]).T)
        medians.append(np.median(err))
        _, q_true = resect(bearings(poses, DEFAULT), DEFAULT)
        predicted.append(np.median(position_error_std(q_true, sigma, DEFAULT)))
    m = np.array(medians)
    assert np.all(np.diff(m) > 0)
    # tripling the distance: error × ≈ 9 (r/L from 2.6 to 23: near the far-field r² law)
    assert 5.0 < m[1] / m[0] < 13.0 and 6.0 < m[2] / m[1] < 12.0
    # quality predicts the RMS error to first order (median of a Rayleigh-like ≈ 0.8 RMS)
    ratio = m / np.array(predicted)
    assert np.all((ratio > 0.4) & (ratio < 1.5))


# ---------------------------------------------------------------------------------------------
# the single-pose fast path (plain floats) equals the vector path with N = 1

POSE_KINDS = ("random", "far", "circle", "line", "at_beacon", "nan_bearing")


def same_angles(a: np.ndarray, b: np.ndarray, tol: float) -> None:
    """Equal NaN patterns; finite angles equal modulo 2π to ``tol``."""
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    ok = np.isfinite(a)
    assert np.all(np.abs(wrap(a[ok] - b[ok])) <= tol)


def pose_of_kind(kind: str, b: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One pose (3,) of the given kind (see POSE_KINDS) for layout b."""
    if kind == "far":
        return random_poses(rng, b, 1, 2000.0)[0]
    if kind == "circle":
        return points_on_circle(b, rng, 1)[0]
    if kind == "line":  # on the line through two beacons: ToTal's infinite cotangent
        i = int(rng.integers(3))
        s = rng.uniform(-5.0, 6.0)
        return np.append(b[i] + s * (b[(i + 1) % 3] - b[i]), rng.uniform(-np.pi, np.pi))
    if kind == "at_beacon":
        return np.append(b[int(rng.integers(3))], rng.uniform(-np.pi, np.pi))
    return random_poses(rng, b, 1, 20.0)[0]


@settings(max_examples=300, deadline=None)
@given(b=layouts() | st.just(DEFAULT), seed=st.integers(0, 2**32 - 1),
       kind=st.sampled_from(POSE_KINDS), sigma=st.sampled_from([0.0, 1e-3, 0.3]),
       max_range=st.none() | st.floats(0.01, 3.0))
def test_single_pose_bearings_equal_vector_path(
    b: np.ndarray, seed: int, kind: str, sigma: float, max_range: float | None
) -> None:
    """Same wrapping, NaN beyond max_range, and the same seeded noise draw (and rng state)."""
    pose = pose_of_kind(kind, b, np.random.default_rng(seed))
    rng_one, rng_many = np.random.default_rng(seed + 1), np.random.default_rng(seed + 1)
    one = bearings(pose, b, sigma, rng_one if sigma else None, max_range=max_range)
    many = bearings(pose[None, :], b, sigma, rng_many if sigma else None, max_range=max_range)
    assert one.shape == (3,) and many.shape == (1, 3)
    same_angles(one, many[0], 1e-12)
    assert np.all((one[np.isfinite(one)] > -np.pi) & (one[np.isfinite(one)] <= np.pi))
    assert rng_one.random() == rng_many.random()  # the generators advanced alike


@settings(max_examples=400, deadline=None)
@given(b=layouts() | st.just(DEFAULT), seed=st.integers(0, 2**32 - 1),
       kind=st.sampled_from(POSE_KINDS), sigma=st.sampled_from([0.0, 1e-3, 0.3]))
def test_single_pose_resect_equals_vector_path(
    b: np.ndarray, seed: int, kind: str, sigma: float
) -> None:
    """Pose, quality and the NaN gates agree to rounding: random, far, on the circle (NaN), on a
    line through two beacons, at a beacon, a NaN bearing (quality 0), noisy bearings."""
    rng = np.random.default_rng(seed)
    pose = pose_of_kind(kind, b, rng)
    br = bearings(pose, b, sigma, rng if sigma else None)
    if kind == "nan_bearing":
        br[int(rng.integers(3))] = np.nan
    p1, q1 = resect(br, b)
    pn, qn = resect(br[None, :], b)
    assert p1.shape == (3,) and np.ndim(q1) == 0 and type(q1) is type(qn[0])
    np.testing.assert_array_equal(np.isnan(p1), np.isnan(pn[0]))
    scale = max(beacon_spacing(b), float(np.hypot(*pn[0, :2])) if np.isfinite(pn[0, 0]) else 0.0)
    np.testing.assert_allclose(p1[:2], pn[0, :2], rtol=0, atol=1e-12 * scale)
    same_angles(p1[2:], pn[0, 2:], 1e-12)
    np.testing.assert_allclose(q1, qn[0], rtol=1e-9, atol=0)
    if kind == "circle" and sigma == 0:  # noisy bearings are off the circle: usable
        assert np.all(np.isnan(p1)) and q1 < QUALITY_MIN
    if kind == "nan_bearing":
        assert np.all(np.isnan(p1)) and q1 == 0.0
    if kind == "random" and sigma == 0 and clearance(pose[None, :2], b)[0] > CIRCLE_MARGIN:
        assert np.all(np.isfinite(p1))  # the usual case is exercised, not only the gates


def test_single_pose_input_errors_name_the_function() -> None:
    with pytest.raises(ValueError, match=r"positioning\.resect: beacons must be finite"):
        resect(np.zeros(3), np.array([[0.0, 0.0], [1.0, np.inf], [0.0, 1.0]]))
    with pytest.raises(ValueError, match=r"sensing\.bearings: beacons 1 and 2 coincide"):
        bearings(np.zeros(3), np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]]))
    with pytest.raises(ValueError, match=r"sensing\.bearings: sigma > 0 needs"):
        bearings(np.zeros(3), DEFAULT, 0.1)
