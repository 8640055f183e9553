"""Detours past a standing body (artpark_core.detour): who stands, where the via-point lies and
that it clears the blocker, which side is taken, when the blocker is passed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from artpark_core.avoidance import cover, cover_centres
from artpark_core.detour import (
    LEAD,
    STAND_TIME,
    VIA_MARGIN,
    Stillness,
    choose_via,
    detour_line,
    passed,
    via_is_free,
    via_point,
    virtual_target,
)
from artpark_core.robot import RobotParams

P = RobotParams()
PERIOD = 0.05
ME = np.array([0.0, 0.0, 0.0, 0.0])
"""the module: at the origin heading +x"""
AHEAD = np.array([0.5, 0.0, math.pi / 2, 0.0])
"""a blocker across its way, 0.5 m ahead"""


def test_a_still_neighbour_stands_after_the_stand_time_despite_sensing_noise() -> None:
    rng = np.random.default_rng(3)
    s = Stillness(PERIOD)
    steps = round(STAND_TIME / PERIOD)
    for k in range(steps + 1):
        noise = np.array([*rng.normal(0, 0.002, 2), rng.normal(0, 0.02), 0.0])
        s.update({"m2": AHEAD + noise})
        assert s.standing("m2") is (k >= steps)


def test_a_driving_or_folding_neighbour_never_stands_and_one_out_of_sight_starts_anew() -> None:
    s = Stillness(PERIOD)
    for k in range(200):
        driving = AHEAD + np.array([0.0, 0.01 * k, 0.0, 0.0])  # 0.2 m/s
        folding = AHEAD + np.array([0.0, 0.0, 0.0, 0.01 * k])  # P fixed, the body folds
        s.update({"m2": driving, "m3": folding, "m4": AHEAD})
        assert not s.standing("m2") and not s.standing("m3")
    assert s.standing("m4")
    s.update({"m2": AHEAD})  # m4 out of sight: forgotten
    s.update({"m2": AHEAD, "m4": AHEAD})
    assert s.still_for("m4") == 0.0 and not s.standing("m4")


@settings(max_examples=60, deadline=None)
@given(bx=st.floats(0.35, 1.5), by=st.floats(-0.3, 0.3), bpsi=st.floats(-math.pi, math.pi),
       bphi=st.floats(-1.0, 1.0), side=st.sampled_from([1.0, -1.0]), reverse=st.booleans())
def test_the_via_point_clears_the_blocker_on_the_side_asked(bx: float, by: float, bpsi: float,
                                                            bphi: float, side: float,
                                                            reverse: bool) -> None:
    """Standing straight at the via-point along the line, the module keeps its covers
    ``VIA_MARGIN`` clear of the blocker's, whatever the blocker's pose; the point is on the
    side asked, abreast of the blocker, headed along the line (against it in reverse)."""
    q = np.array([0.0, 0.0, math.pi if reverse else 0.0, 0.0])
    blocker = np.array([bx, by, bpsi, bphi])
    via = via_point(q, P, blocker, P, side, reverse)
    assert via_is_free(via, P, blocker[None], [P], margin=VIA_MARGIN - 1e-9)
    t, n = detour_line(q, P, blocker, P)
    c_b = cover_centres(blocker, P).mean(axis=0)
    assert side * float(n @ (via[:2] - c_b)) >= 2 * cover(P)[2] + VIA_MARGIN - 1e-12
    assert float(t @ (via[:2] - c_b)) == pytest.approx(0.0, abs=1e-12)
    heading = np.array([math.cos(via[2]), math.sin(via[2])])
    assert float(heading @ t) == pytest.approx(-1.0 if reverse else 1.0)


def test_the_via_point_reaches_past_the_blocker_extent_not_just_its_centre() -> None:
    """A blocker lying across the line: the via-point clears its far end, not its middle."""
    def offset(blocker: np.ndarray) -> float:
        _, n = detour_line(ME, P, blocker, P)
        return float(n @ (via_point(ME, P, blocker, P, 1.0)[:2]
                          - cover_centres(blocker, P).mean(axis=0)))

    half = float(np.hypot(*np.diff(cover_centres(ME, P), axis=0)[0])) / 2  # 7 cm
    along = np.array([0.5, 0.0, 0.0, 0.0])  # lying along the line
    across = np.array([0.5, -0.10, -math.pi / 2, 0.0])  # across it, centred on it
    assert offset(across) == pytest.approx(offset(along) + half)


def test_the_side_nearer_the_goal_is_taken_unless_it_is_occupied() -> None:
    others = AHEAD[None]
    left = choose_via(ME, P, 0, others, [P], goal=np.array([2.0, 1.0]))
    right = choose_via(ME, P, 0, others, [P], goal=np.array([2.0, -1.0]))
    assert left is not None and right is not None
    assert left[1] > 0 > right[1]
    # a second body where the left via-point would be: the right side instead
    crowd = np.array([AHEAD, [left[0] + 0.1, left[1], 0.0, 0.0]])
    other_side = choose_via(ME, P, 0, crowd, [P, P], goal=np.array([2.0, 1.0]))
    assert other_side is not None and other_side[1] < 0
    # and bodies on both sides: no detour
    both = np.array([*crowd, [right[0] + 0.1, right[1], 0.0, 0.0]])
    assert choose_via(ME, P, 0, both, [P, P, P], goal=np.array([2.0, 1.0])) is None


def test_without_a_goal_the_side_the_travel_leans_to() -> None:
    """Heading a little to the left of the blocker → left; a little to the right → right."""
    for psi, sign in ((0.2, 1.0), (-0.2, -1.0)):
        q = np.array([0.0, 0.0, psi, 0.0])
        via = choose_via(q, P, 0, AHEAD[None], [P])
        assert via is not None and np.sign(via[1]) == sign


def test_a_blocker_beside_the_way_or_behind_gets_no_detour() -> None:
    beside = np.array([[0.0, 0.5, 0.0, 0.0]])
    assert choose_via(ME, P, 0, beside, [P]) is None
    behind = np.array([[-0.5, 0.0, 0.0, 0.0]])
    assert choose_via(ME, P, 0, behind, [P]) is None
    assert choose_via(ME, P, 0, behind, [P], reverse=True) is not None  # reversing into it


def test_the_virtual_target_lies_lead_beyond_the_via_point_in_the_travel_direction() -> None:
    via = np.array([1.0, 2.0, math.pi / 2])
    assert virtual_target(via) == pytest.approx([1.0, 2.0 + LEAD, math.pi / 2])
    assert virtual_target(via, reverse=True) == pytest.approx([1.0, 2.0 - LEAD, math.pi / 2])


def test_passed_only_once_every_cover_is_beyond_the_blockers() -> None:
    t, _ = detour_line(ME, P, AHEAD, P)
    via = via_point(ME, P, AHEAD, P, 1.0)
    abreast = np.array([via[0], via[1], 0.0, 0.0])
    assert not passed(ME, P, AHEAD, P, t) and not passed(abreast, P, AHEAD, P, t)
    ahead = abreast + np.array([0.5, 0.0, 0.0, 0.0])
    assert passed(ahead, P, AHEAD, P, t)
