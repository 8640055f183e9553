"""The robot side's "arrived" decision (artpark_core.arrival) on crafted estimate sequences, and
the latch it drives in the single-module loop: the final errors on the truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from artpark_core.arrival import Arrival, ArrivalTuning
from artpark_core.closed_loop import simulate
from artpark_core.controllers import make_controller
from artpark_core.estimation import make_estimator
from artpark_core.kinematics import beacons_in_target
from artpark_core.robot import ParamError, RobotParams, Tolerance

TOL = Tolerance()  # 5 mm, 1°, aim 0.5 mm
DT = 0.05


def est(x: float, y: float = 0.0, psi_deg: float = 0.0) -> np.ndarray:
    return np.array([x, y, math.radians(psi_deg), 0.0])


def feed(arrival: Arrival, xs: list[np.ndarray]) -> list[bool]:
    return [arrival.update(s) for s in xs]


def test_aim_is_validated_against_the_position_tolerance():
    assert Tolerance().aim_position == pytest.approx(0.0005)
    assert Tolerance(position=0.002, aim=0.001).aim_position == 0.001
    for bad in (0.0, -0.001, 0.005, 0.006, math.inf):
        with pytest.raises(ParamError, match="aim"):
            Tolerance(aim=bad)


def test_arrives_at_the_aim_and_not_before():
    a = Arrival(TOL, DT)
    # a straight final approach, 5 mm → 0.2 mm, shrinking by a quarter each step
    xs = [-0.005 * 0.75**k for k in range(15)]
    out = feed(a, [est(x) for x in xs])
    first = out.index(True)
    assert abs(xs[first]) <= TOL.aim_position < abs(xs[first - 1])
    assert all(out[first:]) and a.reason == "aim" and a.attempts == len(out) - first


def test_inside_the_tolerance_but_still_improving_is_not_arrived():
    a = Arrival(TOL, DT)
    # 4.5 mm → 0.6 mm at a steady 0.1 mm a step (2 mm/s): inside the tolerance, never at
    # the aim, and each window's mean 0.3 mm below the one before (> min_gain)
    xs = np.linspace(-0.0045, -0.0006, 40)
    assert not any(feed(a, [est(x) for x in xs]))


def test_arrives_once_it_no_longer_improves_inside_the_tolerance():
    a = Arrival(TOL, DT)
    rng = np.random.default_rng(3)
    # x converged, a lateral 2 mm left over, estimate noise 0.2 mm: stalls at 2 mm
    seq = [est(-0.0001 * rng.standard_normal(), 0.002 + 0.0002 * rng.standard_normal())
           for _ in range(40)]
    out = feed(a, seq)
    assert True in out and a.reason == "stalled"
    assert out.index(True) >= 2 * a.n - 1  # needs two full windows of history


def test_stalled_outside_the_tolerance_or_with_a_heading_error_is_not_arrived():
    a = Arrival(TOL, DT)
    assert not any(feed(a, [est(-0.006)] * 40))  # stuck 6 mm short
    b = Arrival(TOL, DT)
    assert not any(feed(b, [est(0.0, psi_deg=1.5)] * 40))  # at the aim, 1.5° off


def test_no_estimate_breaks_the_history_and_a_failed_engage_holds_off():
    a = Arrival(TOL, DT)
    assert not a.update(np.full(4, np.nan))
    assert a.update(est(-0.0002))
    a.failed()
    hold = round(ArrivalTuning().retry_after / DT)
    out = feed(a, [est(-0.0002)] * (hold + 1))
    assert not any(out[:hold]) and out[hold] and a.attempts == 2


# ---------------------------------------------------------------------------------------------
# closed loop: the latch closes on the truth, once the robot side has arrived on its estimate

PARAMS = RobotParams()
PI = math.pi
SWEEP = [(e, th1, th2, 0.2) for e in (0.8, 3.0) for th1 in (0.0, PI / 2, PI, -PI / 2)
         for th2 in (0.4, PI - 0.3)]


@pytest.mark.parametrize("start", SWEEP)
def test_beacon_docking_ends_well_inside_the_tolerance_on_the_truth(start):
    sigma = math.radians(0.2)
    ekf = make_estimator("ekf", PARAMS, beacons_in_target(PARAMS, PARAMS), sigma)
    tr = simulate(PARAMS, make_controller("docking", PARAMS), np.array(start), duration=60.0,
                  dt=0.01, feedback="beacons", sigma=sigma, rng=np.random.default_rng(5),
                  estimator=ekf, hold=True, stop_when_docked=True)
    check = tr.final_check
    assert tr.docked and check.docked
    assert check.position_error <= 0.002  # the latch used to close at 4–5 mm
    # the robot had stopped when the latch closed: the last two truths are one and the same
    assert tr.v[-2] == 0.0 and tr.omega[-2] == 0.0
    assert (tr.x[-1], tr.y[-1]) == (tr.x[-2], tr.y[-2])


def test_passing_through_the_tolerance_does_not_latch():
    """With an aim the robot never reaches, it drives through the 5 mm zone without docking
    until its estimate stops improving — the latch does not close on the way in."""
    tol = Tolerance(aim=1e-9)
    tr = simulate(PARAMS, make_controller("docking", PARAMS), np.array([1.0, 0.0, 0.0, 0.0]),
                  duration=30.0, dt=0.01, hold=True, tolerance=tol)
    inside = np.flatnonzero(np.hypot(tr.x, tr.y) <= tol.position)
    assert tr.docked and tr.time_to_dock is not None
    assert tr.t[inside[0]] < tr.time_to_dock - 0.2  # inside for a while before it latched
    assert tr.final_check.position_error < 5e-4
