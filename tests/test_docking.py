"""The ``docking`` controller: docks exactly and straight, within the limits."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from artpark_core.closed_loop import simulate
from artpark_core.controllers import make_controller
from artpark_core.controllers.docking import DockingController, mirror_state, unmirror_command
from artpark_core.kinematics import from_polar, rear_frame, to_polar
from artpark_core.montecarlo import PHI_OK_DEG, RunSpec, random_starts, run_start, summarize
from artpark_core.planning.dubins import DUBINS_WORDS, dubins_paths, dubins_segments
from artpark_core.plant import rk4_step
from artpark_core.robot import RobotParams
from artpark_swarm.cli import main

PARAMS = RobotParams()  # default limits: 0.3 m/s, 1 rad/s, 60 deg
PI = math.pi
PAPER_STARTS = [(5, -PI / 4, -PI / 4, 0), (5, -PI / 4, PI, 0), (5, 3 * PI / 4, PI, 0),
                (5, PI, PI, 0)]


def dock(start: tuple[float, ...], duration: float = 60.0, hold: bool = True):
    ctrl = make_controller("docking", PARAMS)
    return simulate(PARAMS, ctrl, np.array(start, float), duration=duration, dt=0.01,
                    hold=hold, stop_when_docked=hold)


def assert_docked_straight(tr) -> None:
    chk = tr.final_check
    pos, head = chk.position_error, chk.heading_error
    assert tr.docked
    assert pos <= PARAMS.tolerance.position
    assert head <= PARAMS.tolerance.heading
    assert abs(math.degrees(tr.phi[-1])) <= PHI_OK_DEG


@pytest.mark.parametrize("start", PAPER_STARTS, ids=["fig3", "fig4", "fig5", "fig6"])
def test_docks_straight_from_the_papers_starts(start):
    assert_docked_straight(dock(start))


SWEEP = [(e, th1, th2, phi) for e in (0.6, 2.5) for th1 in (0.0, PI / 2, PI, -PI / 2)
         for th2, phi in ((0.3, 0.4), (PI - 0.2, -0.4))]


@pytest.mark.parametrize("start", SWEEP)
def test_docks_straight_from_a_sweep_of_starts(start):
    assert_docked_straight(dock(start))


def test_converges_without_hold_and_then_stays():
    """No hold: the truth keeps approaching the target and the command dies out (no stall
    short of it, no wandering off)."""
    tr = dock((2.0, 2.0, 1.0, 0.3), duration=40.0, hold=False)
    chk = tr.final_check
    pos, head = chk.position_error, chk.heading_error
    assert pos < PARAMS.tolerance.position and head < PARAMS.tolerance.heading
    assert abs(tr.v[-1]) < 1e-3 and abs(tr.omega[-1]) < 1e-2
    late = np.hypot(tr.x[-500:], tr.y[-500:])
    assert np.all(late < PARAMS.tolerance.position)


def test_reverses_where_that_is_shorter():
    """Ahead of the target facing away (Fig 6's start): back straight in instead of looping."""
    tr = dock((3.0, PI, PI, 0.0))
    assert tr.v[0] < 0
    assert tr.time_to_dock is not None
    assert tr.time_to_dock < 1.5 * 3.0 / PARAMS.limits.v_max
    assert_docked_straight(tr)


BESIDE = [np.array([x, y, psi, 0.0]) for x in (-0.3, -0.93, -1.56) for y in (-2.0, -1.5, 1.5, 2.0)
          for psi in np.linspace(-PI, PI, 12, endpoint=False)]
"""Starts behind the target's line and out to the side, every heading (target frame)."""


def test_with_a_body_beyond_the_target_it_docks_forward_from_behind():
    """Where reversing in is the shorter way (the front then comes from beyond the target, x > 0,
    through where a leader's body stands), ``beyond_free = False`` docks forward instead: from
    every such start in the sweep it docks straight, and P never comes within 0.5 m of the
    docking line beyond the target; with the floor free it reverses in from there."""
    ctrl = make_controller("docking", PARAMS)
    starts = [s for s in BESIDE if (c := ctrl.costs(s))["reverse"] < c["forward"]]
    assert len(starts) >= 6
    through = 0
    for s in starts:
        for free in (True, False):
            ctrl = make_controller("docking", PARAMS)
            ctrl.beyond_free = free
            tr = simulate(PARAMS, ctrl, to_polar(s), duration=60.0, dt=0.01, hold=True,
                          stop_when_docked=True)
            assert_docked_straight(tr)
            beyond = np.any((tr.x > 0.01) & (np.abs(tr.y) < 0.5))
            if free:
                through += bool(beyond) and ctrl.mode == "reverse"
            else:
                assert ctrl.mode == "forward" and not beyond, s
    assert through == len(starts)


angles = st.floats(-PI, PI, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-6, 6), y=st.floats(-6, 6), psi=angles,
       phi=st.floats(-math.radians(60), math.radians(60)), steps=st.integers(0, 3))
def test_never_commands_beyond_the_limits(x, y, psi, phi, steps):
    lim = PARAMS.limits
    ctrl = DockingController(PARAMS)
    q = np.array([x, y, psi, phi])
    for _ in range(steps + 1):
        v, omega = ctrl.command(q)
        assert abs(v) <= lim.v_max + 1e-12
        assert abs(omega) <= lim.omega_max + 1e-12
        if abs(phi) >= lim.phi_max - 1e-12:
            assert omega * math.copysign(1.0, phi) <= 0.0  # never pushes into the stop
        q = rk4_step(q, np.array([v, omega]), 0.01, PARAMS)


@settings(max_examples=100, deadline=None)
@given(x=st.floats(-3, 3), y=st.floats(-3, 3), psi=angles, phi=st.floats(-1.0, 1.0))
def test_mirror_is_an_involution(x, y, psi, phi):
    q = np.array([x, y, psi, phi])
    back = mirror_state(mirror_state(q, PARAMS), PARAMS)
    assert np.allclose(back[:2], q[:2], atol=1e-9)
    assert abs(math.remainder(back[2] - psi, 2 * PI)) < 1e-9 and abs(back[3] - phi) < 1e-12


def test_unmirrored_command_drives_the_rear_axle_as_asked():
    """The mirrored robot asks for rear-axle speed −v' and joint rate −ω': the plant agrees."""
    q = np.array([0.3, -0.2, 0.7, 0.5])
    v_m, om_m = 0.2, 0.4
    v, omega = unmirror_command(v_m, om_m, q[3], PARAMS)
    dt = 1e-5
    r0, r1 = rear_frame(q, PARAMS), rear_frame(rk4_step(q, np.array([v, omega]), dt, PARAMS),
                                               PARAMS)
    vel = (r1[:2] - r0[:2]) / dt
    heading = np.array([math.cos(r0[2]), math.sin(r0[2])])
    assert vel @ heading == pytest.approx(-v_m, rel=1e-4)
    assert (rk4_step(q, np.array([v, omega]), dt, PARAMS)[3] - q[3]) / dt == pytest.approx(
        -om_m, rel=1e-6)


def test_dubins_paths_reach_the_goal():
    rng = np.random.default_rng(3)
    for _ in range(50):
        start = [*rng.uniform(-2, 2, 2), rng.uniform(-PI, PI)]
        goal = [*rng.uniform(-2, 2, 2), rng.uniform(-PI, PI)]
        paths = dubins_paths(start, goal, 0.3)
        assert paths and set(paths) <= set(DUBINS_WORDS)
        for word, lengths in paths.items():
            segs = dubins_segments(start, word, lengths, 0.3)
            end = segs[-1].end()
            assert math.hypot(end[0] - goal[0], end[1] - goal[1]) < 1e-7
            assert abs(math.remainder(end[2] - goal[2], 2 * PI)) < 1e-7


def test_random_starts_are_in_range_and_seeded():
    a = random_starts(500, np.random.default_rng(9))
    b = random_starts(500, np.random.default_rng(9))
    assert np.array_equal(a, b)
    assert a[:, 0].min() >= 0.5 and a[:, 0].max() <= 5.0
    assert np.all(np.abs(a[:, 1:3]) <= PI) and np.all(np.abs(a[:, 3]) <= math.radians(30))


def test_a_failing_start_is_reported():
    """The paper's law under the default limits misses the target from Fig 3's start: the
    Monte Carlo marks it failed and lists it."""
    spec = RunSpec(controller="paper", estimator=None, sigma=0.0, duration=20.0)
    good = run_start(RunSpec(controller="docking", estimator=None, sigma=0.0), 0,
                     PAPER_STARTS[0])
    bad = run_start(spec, 1, PAPER_STARTS[0])
    assert good.success and not bad.success
    summary = summarize([good, bad])
    assert summary["failures"] == [1]
    assert summary["success_rate"] == 0.5
    start = from_polar(np.array(PAPER_STARTS[0], float))
    assert start[0] < 0  # sanity: the start really is behind the target


def test_bench_cli_json_lists_failures(capsys):
    code = main(["bench-docking", "--n", "2", "--duration", "1", "--workers", "1", "--json",
                 "--controllers", "docking"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["default"] == "docking"
    assert set(out["controllers"]) == {"paper", "docking"}
    row = out["controllers"]["docking"]
    for key in ("n", "success_rate", "time_ratio_median", "time_ratio_p95", "final_phi_deg_p95",
                "final_position_error_p95", "final_heading_error_deg_p95"):
        assert key in row
    # one second is too short to dock from >= 0.5 m: every start fails, and is listed
    assert row["n"] == 2 and row["success_rate"] == 0.0
    assert len(out["failing_starts"]["docking"]) == 2


@pytest.mark.parametrize("argv", [["--n", "0"], ["--controllers", "nope"],
                                  ["--noise-deg", "-1"], ["--estimator", "nope"],
                                  ["--out", "/proc/no/such/dir"]])
def test_bench_cli_bad_arguments_exit_2(argv, capsys):
    assert main(["bench-docking", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "error" in err
