"""Hidden beacons (artpark_core/occlusion.py): hand-made sight lines through, past, along and
onto rectangles, the corner case, real module outlines, and a property test against an
independent brute-force test of sampled points on the sight line."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from artpark_core.contact import TOUCH, boxes
from artpark_core.kinematics import beacons_world, body_reach, docking_target
from artpark_core.occlusion import hidden_beacons, near_sight_lines
from artpark_core.robot import RobotParams

P = RobotParams()
UNIT = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]])
"""One occluder: the unit square, counter-clockwise."""


def hidden(camera: tuple[float, float], *beacons: tuple[float, float],
           occluders: np.ndarray = UNIT) -> list[bool]:
    return hidden_beacons(np.array(camera), np.array(beacons), occluders).tolist()


# -- hand-made ---------------------------------------------------------------------------------


def test_a_body_across_the_sight_line_hides_only_the_beacons_behind_it() -> None:
    assert hidden((-1.0, 0.5), (2.0, 0.5), (-0.5, 0.5), (2.0, 3.0), (2.0, 1.5)) == [
        True, False, False, True]


def test_a_body_beside_or_behind_the_camera_hides_nothing() -> None:
    assert hidden((-1.0, 0.5), (-3.0, 0.5), (-1.0, 3.0), (2.0, -2.0)) == [False, False, False]


def test_touching_a_corner_or_running_along_an_edge_is_not_crossing() -> None:
    # the line x + y = 2 meets the square only at its corner (1, 1)
    assert hidden((0.0, 2.0), (2.0, 0.0)) == [False]
    # x + y = 2 − 1e-6 cuts the corner 5e-7 deep: hidden (the tolerance is 1e-9)
    d = 1e-6
    assert hidden((0.0, 2.0 - d), (2.0 - d, 0.0)) == [True]
    assert hidden((-1.0, 1.0), (2.0, 1.0)) == [False]  # along the top edge
    assert hidden((-1.0, 1.0 - 1e-6), (2.0, 1.0 - 1e-6)) == [True]  # just inside it


def test_a_beacon_on_an_outline_is_hidden_only_behind_the_body() -> None:
    assert hidden((-1.0, 0.5), (0.0, 0.5)) == [False]  # on the near edge
    assert hidden((-1.0, 0.5), (1.0, 0.5)) == [True]  # on the far edge: through the body
    assert hidden((-1.0, 0.0), (0.0, 0.0)) == [False]  # on the near corner


def test_a_camera_inside_a_body_sees_nothing_and_no_body_hides_nothing() -> None:
    assert hidden((0.5, 0.5), (3.0, 3.0), (-2.0, 0.5)) == [True, True]
    assert hidden((0.5, 0.5), (3.0, 3.0), occluders=np.empty((0, 4, 2))) == [False]


def test_the_corners_may_run_either_way_round_and_any_occluder_hides() -> None:
    clockwise = UNIT[:, ::-1]
    far = UNIT + np.array([5.0, 0.0])
    both = np.concatenate([far, clockwise])
    assert hidden((-1.0, 0.5), (2.0, 0.5), (7.0, 0.5), (4.0, 3.0), occluders=both) == [
        True, True, False]
    assert hidden((-1.0, 0.5), (4.0, 0.5), occluders=far) == [False]
    assert hidden((-1.0, 0.5), (7.0, 0.5), occluders=far) == [True]


def test_bad_shapes_are_refused_with_one_line() -> None:
    with pytest.raises(ValueError, match="camera must have shape"):
        hidden_beacons(np.zeros(3), np.zeros((3, 2)), UNIT)
    with pytest.raises(ValueError, match="beacons must have shape"):
        hidden_beacons(np.zeros(2), np.zeros(3), UNIT)
    with pytest.raises(ValueError, match="occluders must have shape"):
        hidden_beacons(np.zeros(2), np.zeros((3, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="tol must be"):
        hidden_beacons(np.zeros(2), np.zeros((3, 2)), UNIT, tol=-1.0)


# -- real modules ------------------------------------------------------------------------------


def test_a_module_parked_across_the_approach_hides_the_leaders_beacons() -> None:
    leader = np.array([0.0, 0.0, 0.0, 0.0])
    target = docking_target(leader, P, P)
    camera = target[:2] - np.array([1.0, 0.0])  # a follower 1 m behind its docking target
    beacons = beacons_world(leader, P)
    across = np.array([camera[0] + 0.5, 0.0, math.pi / 2, 0.0])  # P on the approach line
    occluders = boxes(across[None], P).reshape(-1, 4, 2)
    assert hidden_beacons(camera, beacons, occluders).all()
    aside = across + np.array([0.0, 0.5, 0.0, 0.0])  # half a metre to the side: clear
    assert not hidden_beacons(camera, beacons, boxes(aside[None], P).reshape(-1, 4, 2)).any()
    # why the world side never counts the leader's own bodies: A and C sit on the rear body's
    # sides at the axle, 3 cm inside its rear face, so the rear body itself would hide them
    own = boxes(leader[None], P).reshape(-1, 4, 2)
    assert hidden_beacons(camera, beacons, own).tolist() == [True, False, True]


# -- property ----------------------------------------------------------------------------------


def rect(cx: float, cy: float, hx: float, hy: float, angle: float) -> np.ndarray:
    """Corners (4, 2), counter-clockwise, of a rectangle of half sizes (hx, hy)."""
    c, s = math.cos(angle), math.sin(angle)
    local = np.array([[hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]])
    return np.array([cx, cy]) + local @ np.array([[c, s], [-s, c]])


def depth_inside(pts: np.ndarray, cx: float, cy: float, hx: float, hy: float,
                 angle: float) -> np.ndarray:
    """How deep points (S, 2) are inside the rectangle (negative outside): 1-Lipschitz."""
    d = pts - np.array([cx, cy])
    c, s = math.cos(angle), math.sin(angle)
    u, v = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
    return np.minimum(hx - np.abs(u), hy - np.abs(v))


coord = st.floats(-3.0, 3.0)
half = st.floats(0.01, 1.5)
spin = st.floats(-math.pi, math.pi)


@settings(max_examples=300, deadline=None)
@given(camera=st.tuples(coord, coord), beacon=st.tuples(coord, coord),
       rects=st.lists(st.tuples(coord, coord, half, half, spin), min_size=1, max_size=4))
def test_agrees_with_sampled_points_on_the_sight_line(camera, beacon, rects) -> None:
    samples = 4001
    t = np.linspace(0.0, 1.0, samples)[:, None]
    a, b = np.array(camera), np.array(beacon)
    pts = a + t * (b - a)
    step = float(np.hypot(*(b - a))) / (samples - 1)
    deepest = max(float(depth_inside(pts, *r).max()) for r in rects)
    # a sampled point deeper than the tolerance is on the segment; between samples the depth
    # (1-Lipschitz) rises at most half a sample spacing above the deepest sample
    assume(deepest > TOUCH or deepest + step / 2 + 1e-12 < TOUCH)
    got = hidden_beacons(a, b[None], np.array([rect(*r) for r in rects]))
    assert got.tolist() == [deepest > TOUCH]


@given(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi))
def test_both_bodies_lie_within_body_reach_of_p_at_any_body_angle(psi, phi):
    p = RobotParams()
    q = np.array([[0.3, -0.2, psi, phi]])
    corners = boxes(q, p).reshape(-1, 2)
    far = float(np.max(np.hypot(corners[:, 0] - 0.3, corners[:, 1] + 0.2)))
    assert far <= body_reach(p) + 1e-12
    assert body_reach(p) <= p.l1 + p.l2 + p.overhang + p.width / 2  # and not absurdly loose


def test_near_sight_lines_matches_a_brute_force_distance_to_the_segments():
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 1.0, 4001)
    checked = 0
    for _ in range(300):
        camera = rng.uniform(-2, 2, 2)
        beacons = rng.uniform(-2, 2, (3, 2))
        centres = rng.uniform(-3, 3, (5, 2))
        radii = rng.uniform(0.05, 1.0, 5)
        pts = camera + t[:, None, None] * (beacons - camera)[None]  # (T, M, 2)
        d = np.hypot(*(pts[None] - centres[:, None, None, :]).transpose(3, 0, 1, 2))
        least = d.reshape(5, -1).min(axis=1)
        clear = np.abs(least - radii) > 2e-3  # the sampling is finer than this
        got = near_sight_lines(camera, beacons, centres, radii)
        assert np.array_equal(got[clear], (least <= radii)[clear])
        checked += int(clear.sum())
    assert checked > 1000


def test_leaving_out_the_bodies_far_from_every_sight_line_hides_the_same_beacons():
    p = RobotParams()
    rng = np.random.default_rng(11)
    hidden_any = pruned = 0
    for _ in range(400):
        leader = np.array([0.0, 0.0, rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5)])
        camera = docking_target(leader, p, p)[:2] + rng.uniform([-2.0, -1.0], [-0.2, 1.0])
        beacons = beacons_world(leader, p)
        others = np.column_stack([rng.uniform(-3, 1, 8), rng.uniform(-2, 2, 8),
                                  rng.uniform(-np.pi, np.pi, 8), rng.uniform(-1, 1, 8)])
        every = hidden_beacons(camera, beacons, boxes(others, p).reshape(-1, 4, 2))
        near = near_sight_lines(camera, beacons, others[:, :2], np.full(8, body_reach(p)))
        some = hidden_beacons(camera, beacons, boxes(others[near], p).reshape(-1, 4, 2))
        assert np.array_equal(every, some)
        hidden_any += int(every.any())
        pruned += int((~near).sum())
    assert hidden_any > 20  # the scenes do hide beacons: the check is not vacuous
    assert pruned > 400  # and the broad phase does leave bodies out
