"""A module's parts: the world side's sensors, the robot side's decisions, the cache of leader
and other modules' states (no processes, no network), and its chain link on real zenoh on
loopback (no processes)."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from artpark_core.contact import contacts
from artpark_core.kinematics import (
    beacons_in_target,
    beacons_world,
    compose,
    docking_target,
    state_in_frame,
)
from artpark_core.sensing import bearings
from artpark_protocol import checks
from artpark_protocol.config import SwarmConfig, ZenohSettings
from artpark_protocol.keys import KeySpace
from artpark_protocol.messages import Assignment, ModuleState, Rejected
from modules.leader_state import StateCache
from modules.robot import VIA_REACHED, RobotSide
from modules.sensors import Readings
from modules.world import WorldSide


def config(modules: list[dict], modules_robot: dict[str, dict] | None = None,
           **over: object) -> SwarmConfig:
    mods = [{**m, "robot": (modules_robot or {}).get(m["id"], {})} for m in modules]
    return SwarmConfig.model_validate({"swarm": "s", "modules": mods,
                                       "controller": {"name": "docking"}, **over})


TWO = [{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -0.8, "y": 0.1}]
THREE_APART = [*TWO, {"id": "m3", "x": 3.0, "y": 3.0}]
SMALL = {"l1": 0.02, "l2": 0.02, "width": 0.01, "overhang": 0.0}
"""A thin module (4 cm × 1 cm): in the way of one beacon's sight line, not its neighbours'."""


def dock_m2(robot: RobotSide) -> None:
    robot.assign(Assignment(swarm="s", module="coordinator", step=0, sim_time=0.0, to="m2",
                            task="dock", leader="m1"))


# ---------------------------------------------------------------------------------------------
# world side


def test_the_camera_sees_the_leaders_beacons_with_seeded_noise():
    c = config(TWO, perception={"sigma_deg": 0.5})
    lead = np.asarray(c.module("m1").q0())
    a, b = WorldSide(c, "m2"), WorldSide(c, "m2")
    ra, truth, events = a.sense(0, 0.0, "m1", lead)
    rb, _, _ = b.sense(0, 0.0, "m1", lead)
    assert np.array_equal(ra.bearings, rb.bearings)  # same seed, same draw
    target = docking_target(lead, c.robot, c.robot)
    local = state_in_frame(a.q, target)
    exact = bearings(local[:3], beacons_in_target(c.robot, c.robot))
    err = np.abs(ra.bearings - exact)
    assert 0 < err.max() < np.radians(3)  # noisy, about σ
    assert ra.pose is None and not ra.latched and not events
    assert truth.target_frame == pytest.approx(list(target))
    assert truth.e == pytest.approx(np.hypot(*local[:2]))


def test_without_a_target_the_only_reading_is_the_encoder():
    c = config(TWO)
    w = WorldSide(c, "m2")
    r, truth, _ = w.sense(0, 0.0, None, None)
    assert r == Readings(phi=0.0) and truth.target_frame is None
    r, _, _ = w.sense(0, 0.0, "m1", None)  # the leader's state not known yet
    assert r.bearings is None and r.pose is None


def test_beacons_beyond_the_range_are_nan():
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -5.0, "y": 0}],
               perception={"max_range": 2.0})
    r, _, _ = WorldSide(c, "m2").sense(0, 0.0, "m1", np.asarray(c.module("m1").q0()))
    assert r.bearings is not None and np.all(np.isnan(r.bearings))


def test_the_latch_closes_when_asked_at_the_target_and_reports_the_truth_errors():
    c = config(TWO)
    lead = np.asarray(c.module("m1").q0())
    w = WorldSide(c, "m2")
    target = docking_target(lead, c.robot, c.robot)
    w.plant.q = np.array([target[0] - 0.003, target[1], target[2], 0.0])
    r, _, events = w.sense(6, 0.3, "m1", lead)
    assert not r.latched and not events  # inside the tolerance, but nobody asked
    w.integrate(np.zeros(2), engage=True)
    r, _, events = w.sense(7, 0.35, "m1", lead)
    assert r.latched and r.bearings is None
    assert [e.kind for e in events] == ["docked"]
    assert events[0].data["position_error"] == pytest.approx(0.003)
    w.plant.q = np.array([target[0] - 0.03, target[1], target[2], 0.0])
    w.integrate(np.zeros(2), engage=True)
    assert not w.sense(8, 0.4, "m1", lead)[0].latched  # asked, but out of tolerance


def test_the_latch_does_not_close_while_the_module_still_moves():
    c = config(TWO)
    lead = np.asarray(c.module("m1").q0())
    w = WorldSide(c, "m2")
    target = docking_target(lead, c.robot, c.robot)
    w.plant.q = np.array([target[0] - 0.004, target[1], target[2], 0.0])
    w.integrate(np.array([0.02, 0.0]), engage=True)  # creeping on at 2 cm/s
    r, _, events = w.sense(7, 0.35, "m1", lead)
    assert not r.latched and not events
    assert np.hypot(*state_in_frame(w.q, target)[:2]) < c.robot.tolerance.position


def test_truth_feedback_is_a_perfect_pose_sensor():
    c = config(TWO, perception={"feedback": "truth"})
    lead = np.asarray(c.module("m1").q0())
    w = WorldSide(c, "m2")
    r, _, _ = w.sense(0, 0.0, "m1", lead)
    assert r.bearings is None
    assert np.allclose(r.pose, state_in_frame(w.q, docking_target(lead, c.robot, c.robot)))


def across(world: WorldSide, leader_q: np.ndarray, beacon: int = 1, at: float = 0.5
           ) -> np.ndarray:
    """A module's state (4,) with P ``at`` of the way along the sight line from ``world``'s P
    to the leader's beacon ``beacon``, lying across it (a body in the way)."""
    p = world.q[:2]
    b = beacons_world(leader_q, world.params)[beacon]
    d = b - p
    mid = p + at * d
    return np.array([mid[0], mid[1], float(np.arctan2(d[1], d[0])) + np.pi / 2, 0.0])


def test_a_body_between_follower_and_leader_hides_the_beacons():
    c = config(THREE_APART, perception={"sigma_deg": 0.5})
    lead = np.asarray(c.module("m1").q0())
    a, b = WorldSide(c, "m2"), WorldSide(c, "m2")
    blocker = across(a, lead)
    ra, _, _ = a.sense(0, 0.0, "m1", lead, others={"m1": lead, "m3": blocker})
    rb, _, _ = b.sense(0, 0.0, "m1", lead, others={"m1": lead, "m3": blocker + [0, 1.0, 0, 0]})
    assert ra.bearings is not None and np.all(np.isnan(ra.bearings))
    assert rb.bearings is not None and np.all(np.isfinite(rb.bearings))  # moved aside: seen
    # the noise was drawn all the same: the next step's draws agree
    ra, _, _ = a.sense(1, 0.05, "m1", lead, others={"m1": lead})
    rb, _, _ = b.sense(1, 0.05, "m1", lead)
    assert np.array_equal(ra.bearings, rb.bearings)


def test_the_leader_itself_and_the_observer_never_occlude_and_occlusion_can_be_off():
    c = config(THREE_APART)
    lead = np.asarray(c.module("m1").q0())
    w = WorldSide(c, "m2")
    # m1 in its own beacons' way (A and C sit inside its rear outline), m2 at its own P
    r, _, _ = w.sense(0, 0.0, "m1", lead, others={"m1": lead, "m2": w.q.copy()})
    assert np.all(np.isfinite(r.bearings))
    off = config(THREE_APART, perception={"occlusion": False})
    w = WorldSide(off, "m2")
    r, _, _ = w.sense(0, 0.0, "m1", lead, others={"m3": across(w, lead)})
    assert np.all(np.isfinite(r.bearings))
    assert WorldSide(c, "m2").sees_others("m1") and not w.sees_others("m1")
    assert not WorldSide(c, "m2").sees_others(None)


def test_a_small_body_hides_one_beacon_only():
    c = config(THREE_APART, modules_robot={"m3": SMALL})
    lead = np.asarray(c.module("m1").q0())
    w = WorldSide(c, "m2")
    blocker = along(w, lead, beacon=0)
    r, _, _ = w.sense(0, 0.0, "m1", lead, others={"m3": blocker})
    assert np.isnan(r.bearings).tolist() == [True, False, False]


def along(world: WorldSide, leader_q: np.ndarray, beacon: int, at: float = 0.85) -> np.ndarray:
    """A module's state (4,) with P ``at`` of the way along the sight line to beacon ``beacon``,
    lying along it (a thin body in the way of that beacon alone)."""
    p = world.q[:2]
    d = beacons_world(leader_q, world.params)[beacon] - p
    mid = p + at * d
    return np.array([mid[0], mid[1], float(np.arctan2(d[1], d[0])), 0.0])


def dock_with_blocker(c: SwarmConfig, place: object, stretch: range, steps: int = 1600
                      ) -> tuple[int | None, list[int]]:
    """m2 docks to a still m1 through its beacons while ``place(world, lead)`` puts m3 in the
    way during ``stretch`` (steps): (the step m2 latched or None, the number of NaN bearings per
    step)."""
    lead = np.asarray(c.module("m1").q0())
    world, robot = WorldSide(c, "m2"), RobotSide(c, "m2")
    dock_m2(robot)
    nans = []
    for k in range(steps):
        others = {"m1": lead}
        if k in stretch and robot.phase == "docking":
            others["m3"] = place(world, lead)  # type: ignore[operator]
        readings, _, _ = world.sense(k, k * 0.05, robot.tracking, lead, others=others)
        nans.append(0 if readings.bearings is None else int(np.isnan(readings.bearings).sum()))
        u, _ = robot.step(readings)
        world.integrate(u, engage=robot.engage)
        if robot.phase == "docked":
            return k, nans
    return None, nans


def test_docking_completes_with_all_beacons_hidden_for_a_stretch():
    c = config(THREE_APART, perception={"sigma_deg": 0.1})
    docked, nans = dock_with_blocker(c, across, range(20, 60))
    assert nans[20:60] == [3] * 40 and not any(nans[:20])  # blind for 2 s: dead reckoning
    assert docked is not None and docked > 60, "did not dock"


def test_docking_completes_with_one_beacon_hidden_for_a_stretch():
    c = config(THREE_APART, perception={"sigma_deg": 0.1}, modules_robot={"m3": SMALL})
    docked, nans = dock_with_blocker(c, lambda w, lead: along(w, lead, beacon=2), range(10, 60))
    assert nans[10:60] == [1] * 50 and not any(nans[:10])
    assert docked is not None and docked > 60, "did not dock"


# ---------------------------------------------------------------------------------------------
# robot side


def test_the_robot_side_never_moves_without_a_task_or_a_reading():
    c = config(TWO)
    robot = RobotSide(c, "m2")
    u, view = robot.step(Readings(phi=0.0, bearings=np.zeros(3)))
    assert robot.phase == "idle" and not u.any() and view.estimate is None
    dock_m2(robot)
    assert robot.phase == "docking" and robot.tracking == "m1"
    u, view = robot.step(Readings(phi=0.0))  # nothing seen
    assert not u.any() and view.estimate is None


def test_robot_docks_with_truth_feedback_and_then_holds_still():
    c = config(TWO, perception={"feedback": "truth"})
    lead = np.asarray(c.module("m1").q0())
    world, robot = WorldSide(c, "m2"), RobotSide(c, "m2")
    dock_m2(robot)
    docked_at = None
    for k in range(1200):
        readings, _, events = world.sense(k, k * 0.05, robot.tracking, lead)
        u, _ = robot.step(readings)
        world.integrate(u, engage=robot.engage)
        if robot.phase == "docked":
            docked_at = k
            break
    assert docked_at is not None, "did not dock within 60 s"
    assert robot.docked_to == "m1" and robot.tracking is None
    # it drove on to its aim on the (here perfect) estimate, well inside the 5 mm tolerance
    assert events[0].data["position_error"] <= c.robot.tolerance.aim_position
    q = world.q.copy()
    for k in range(docked_at + 1, docked_at + 20):
        readings, _, _ = world.sense(k, k * 0.05, robot.tracking, lead)
        assert readings.bearings is None and readings.pose is None  # the camera is off
        u, view = robot.step(readings)
        assert robot.phase == "docked" and view.v == 0 and view.omega == 0
        world.integrate(u, engage=robot.engage)
    assert np.array_equal(world.q, q)


def test_a_module_beside_its_leader_docks_from_behind_never_through_the_leader():
    """From beside the leader, facing away from the chain's line, reversing in would be the
    docking controller's shorter way — its front then comes in from beyond the slot, through
    the leader's body. A dock task comes from behind: m2 docks, and its front point never comes
    within 0.5 m of the docking line beyond the slot."""
    params = config(TWO).robot
    target = docking_target(np.zeros(4), params, params)  # m1 at the origin, heading +x
    x, y, psi = compose(target, np.array([-0.54, 1.39, 1.18]))
    c = config([TWO[0], {"id": "m2", "x": float(x), "y": float(y),
                         "psi_deg": math.degrees(psi)}], perception={"feedback": "truth"})
    lead = np.asarray(c.module("m1").q0())
    world, robot = WorldSide(c, "m2"), RobotSide(c, "m2")
    dock_m2(robot)
    beyond = 0
    for k in range(1600):
        readings, _, _ = world.sense(k, k * 0.05, robot.tracking, lead)
        u, _ = robot.step(readings)
        world.integrate(u, engage=robot.engage)
        local = state_in_frame(world.q, target)
        beyond += bool(local[0] > 0.01 and abs(local[1]) < 0.5)
        if robot.phase == "docked":
            break
    assert robot.phase == "docked", "did not dock within 80 s"
    assert beyond == 0


def test_a_module_at_its_staging_position_but_turned_away_turns_before_it_waits():
    """Standing on its staging pose's position facing the other way, a module is not there
    yet: it waits only once turned to within ``reached_deg`` of the pose's heading."""
    c = config(THREE_APART, perception={"feedback": "truth"})
    world, robot = WorldSide(c, "m2"), RobotSide(c, "m2")
    robot.set_order(["m1", "m2", "m3"])
    pose = [float(world.q[0]), float(world.q[1]), float(world.q[2]) + math.pi]
    robot.assign(Assignment(swarm="s", module="coordinator", step=0, sim_time=0.0, to="m2",
                            task="stage", leader="m1", pose=pose, rank=1))
    others = {m: np.asarray(c.module(m).q0()) for m in ("m1", "m3")}
    phases = []
    for k in range(1200):
        readings, _, _ = world.sense(k, k * 0.05, robot.tracking, None, others=others)
        position, near = world.surroundings(others)
        u, _ = robot.step(replace(readings, position=position, neighbours=near))
        world.integrate(u, engage=robot.engage)
        phases.append(robot.phase)
        if robot.phase == "waiting":
            break
    assert phases[0] == "staging" and phases[-1] == "waiting", phases[-1]
    assert len(phases) > 20  # it drove a manoeuvre first
    off = state_in_frame(world.q, np.array(pose))
    assert math.hypot(off[0], off[1]) <= c.assembly.staging.reached
    assert abs(math.remainder(off[2], math.tau)) <= math.radians(c.assembly.staging.reached_deg)


def test_the_estimator_assumes_the_configured_noise():
    c = config(TWO, perception={"sigma_deg": 0.3})
    robot = RobotSide(c, "m2")
    dock_m2(robot)
    assert robot.estimator is not None
    assert robot.estimator.sigma == pytest.approx(np.radians(0.3))


# ---------------------------------------------------------------------------------------------
# the other modules' states, as the ticks bring them


def st(module: str, step: int, x: float = 0.0) -> ModuleState:
    return ModuleState(swarm="s", module=module, step=step, sim_time=step * 0.05,
                       q=[x, 0.0, 0.0, 0.0], phase="idle")


def test_the_cache_keeps_the_newest_state_of_each_other_module_not_its_own():
    c = StateCache(["m1", "m2", "m3"], me="m2")
    c.take([st("m1", 3, x=1.0), st("m2", 3, x=9.0), st("m3", 3, x=5.0)])
    got = c.others_at_or_before(3)
    assert list(got) == ["m1", "m3"] and got["m1"][0] == 1.0 and got["m3"][0] == 5.0
    assert got["m3"].shape == (4,)
    c.take([st("m3", 4, x=6.0), st("m1", 3, x=1.0)])  # m1 stalled: the coordinator repeats its last
    assert c.others_at_or_before(4) == {"m1": pytest.approx([1, 0, 0, 0]),
                                        "m3": pytest.approx([6, 0, 0, 0])}
    assert list(c.others_at_or_before(3)) == ["m1"]  # m3's newest is of step 4
    c.take([st("m3", 2, x=7.0)])  # an older state never replaces a newer one
    assert c.others_at_or_before(10)["m3"][0] == 6.0
    c.take([st("zz", 5)])  # not a module of the run (a checked tick has none): ignored
    assert [s.module for s in c.latest(10)] == ["m1", "m3"]


def test_the_leader_is_one_of_the_others_and_switching_keeps_what_is_known():
    c = StateCache(["m1", "m2", "m3"], me="m2")
    c.take([st("m1", 4, x=1.0), st("m3", 4, x=7.0)])
    assert c.at_or_before(4) is None  # no leader yet
    c.follow("m3")
    assert c.at_or_before(4)[0] == 7.0 and c.at_or_before(3) is None
    c.follow("m1")
    assert c.at_or_before(4)[0] == 1.0 and c.others_at_or_before(4)["m3"][0] == 7.0
    c.follow(None)
    assert c.at_or_before(4) is None

# ---------------------------------------------------------------------------------------------
# assignments a module cannot follow


def assignment(to: str, task: str, leader: str | None, step: int = 0) -> Assignment:
    return Assignment(swarm="s", module="coordinator", step=step, sim_time=step * 0.05, to=to,
                      task=task, leader=leader)


def test_an_unknown_leader_or_itself_is_refused_and_nothing_changes():
    c = config(TWO)
    robot = RobotSide(c, "m2")
    for a, kind in [(assignment("m2", "dock", "zzz"), checks.UNKNOWN_ID),
                    (assignment("m2", "dock", "m2"), checks.SELF_REFERENCE),
                    (assignment("m1", "dock", "m2"), "misaddressed")]:
        with pytest.raises(Rejected) as info:
            robot.assign(a)
        assert info.value.kind == kind
        assert robot.phase == "idle" and robot.assignment is None and robot.controller is None
    dock_m2(robot)  # a sensible one still works
    assert robot.phase == "docking" and robot.tracking == "m1"


def test_a_docked_module_stays_docked_whatever_it_is_told():
    c = config([*TWO, {"id": "m3", "x": -2.0, "y": 0}])
    robot = RobotSide(c, "m2")
    dock_m2(robot)
    robot.step(Readings(phi=0.0, latched=True))
    assert robot.phase == "docked" and robot.docked_to == "m1"
    for task, leader in [("dock", "m3"), ("dock", "m1"), ("idle", None), ("hold", None)]:
        with pytest.raises(Rejected) as info:
            robot.assign(assignment("m2", task, leader, step=9))
        assert info.value.kind == checks.CONTRADICTORY
        assert (robot.phase, robot.docked_to, robot.leader) == ("docked", "m1", "m1")
        assert robot.controller is None and robot.tracking is None


def test_a_docked_module_undocks_from_its_own_leader_only_and_then_takes_tasks():
    c = config([*TWO, {"id": "m3", "x": -2.0, "y": 0}])
    robot = RobotSide(c, "m2")
    dock_m2(robot)
    robot.step(Readings(phi=0.0, latched=True))
    with pytest.raises(Rejected) as info:
        robot.assign(assignment("m2", "undock", "m3", step=9))
    assert info.value.kind == checks.CONTRADICTORY and robot.docked_to == "m1"
    (event,) = robot.assign(assignment("m2", "undock", "m1", step=10))
    assert event.kind == "undocked" and event.data["leader"] == "m1"
    assert (robot.phase, robot.docked_to, robot.leader) == ("idle", None, None)
    u, _ = robot.step(Readings(phi=0.0))
    assert not np.any(u)  # it stands where the latch opened
    robot.assign(assignment("m2", "dock", "m3", step=11))
    assert robot.phase == "docking" and robot.tracking == "m3"


# ---------------------------------------------------------------------------------------------
# avoidance and detours


def test_an_idle_module_pressed_by_a_higher_priority_one_makes_way():
    """m3, idle and last in the plan, has m2 (docking, higher priority) right against it: after
    ``stuck_time`` it backs off (moves); pressed by a lower-priority one it stays put."""
    c = config(THREE_APART)
    period = c.sim.control_period
    for order, expect_move in ((["m1", "m2", "m3"], True), (["m1", "m3", "m2"], False)):
        robot = RobotSide(c, "m3")
        robot.set_order(order)
        me = np.array([0.0, 0.0, 0.0])
        pusher = np.array([0.19, 0.0, np.pi, 0.0])  # facing m3, covers closer than the margin
        moved = False
        for _ in range(int(3 * c.avoidance.stuck_time / period)):
            u, _ = robot.step(Readings(phi=0.0, position=me, neighbours={"m2": pusher}))
            moved |= bool(np.any(u != 0))
        assert robot.phase == "idle"
        assert moved is expect_move


def stage_past(blocker: np.ndarray, seconds: float = 40.0) -> tuple[float | None, list[str], int]:
    """m2 at the origin heading +x stages at (3, 0) with m3's body standing at ``blocker`` in
    its way (avoidance on, m1 far off): (the sim time it reached its staging pose or None, the
    robot side's notes, the steps with a contact between m2 and m3 on the truth)."""
    mods = [{"id": "m1", "x": -3.0, "y": 3.0}, {"id": "m2", "x": 0.0, "y": 0.0},
            {"id": "m3", "x": float(blocker[0]), "y": float(blocker[1]),
             "psi_deg": math.degrees(blocker[2])}]
    c = config(mods)
    world, robot = WorldSide(c, "m2"), RobotSide(c, "m2")
    robot.set_order(["m1", "m2", "m3"])
    robot.assign(Assignment(swarm="s", module="coordinator", step=0, sim_time=0.0, to="m2",
                            task="stage", leader="m1", pose=[3.0, 0.0, 0.0], rank=1))
    others = {"m1": np.array([-3.0, 3.0, 0.0, 0.0]), "m3": np.asarray(blocker, dtype=float)}
    notes: list[str] = []
    touching = 0
    for k in range(round(seconds / c.sim.control_period)):
        readings, _, _ = world.sense(k, k * 0.05, robot.tracking, None, others=others)
        position, near = world.surroundings(others)
        u, _ = robot.step(replace(readings, position=position, neighbours=near))
        notes += robot.take_notes()
        world.integrate(u, engage=robot.engage)
        touching += bool(contacts(np.array([world.q, others["m3"]]), [c.robot_for("m2")] * 2))
        if robot.phase == "waiting":
            return (k + 1) * c.sim.control_period, notes, touching
    return None, notes, touching


@pytest.mark.parametrize("blocker", [[1.5, 0.0, math.pi / 2, 0.0], [1.5, 0.0, math.pi, 0.0],
                                     [1.5, 0.05, 0.0, 0.0]])
def test_a_staging_module_detours_past_a_body_standing_in_its_way(blocker: list[float]) -> None:
    """The controller plans straight through m3's body; the filter holds m2, and m2 — seeing
    that m3 stands — drives past it by a via-point and on to its staging pose, untouched.
    Measured before the detour (back-offs alone): 34, 41, 28 s; with it about 17 s."""
    reached, notes, touching = stage_past(np.array(blocker))
    assert any(n.startswith("detour past m3") for n in notes)
    assert reached is not None and reached < 25.0
    assert touching == 0


def stage_by(via: list[list[float]], seconds: float = 60.0) -> tuple[float | None, np.ndarray]:
    """m2 at the origin heading +x stages at (3, 0) by way of ``via`` (m1 far off): (the sim
    time it waited at its staging pose or None, its path of P (K, 2))."""
    c = config([{"id": "m1", "x": -3.0, "y": 3.0}, {"id": "m2", "x": 0.0, "y": 0.0}])
    world, robot = WorldSide(c, "m2"), RobotSide(c, "m2")
    robot.set_order(["m1", "m2"])
    robot.assign(Assignment(swarm="s", module="coordinator", step=0, sim_time=0.0, to="m2",
                            task="stage", leader="m1", pose=[3.0, 0.0, 0.0], via=via, rank=1))
    others = {"m1": np.array([-3.0, 3.0, 0.0, 0.0])}
    path = []
    for k in range(round(seconds / c.sim.control_period)):
        readings, _, _ = world.sense(k, k * 0.05, robot.tracking, None, others=others)
        position, near = world.surroundings(others)
        u, _ = robot.step(replace(readings, position=position, neighbours=near))
        world.integrate(u, engage=robot.engage)
        path.append(world.q[:2].copy())
        if robot.phase == "waiting":
            return (k + 1) * c.sim.control_period, np.array(path)
    return None, np.array(path)


def test_a_staging_module_passes_its_via_points_in_order_then_waits_at_its_pose() -> None:
    """Straight on, m2 never strays from the line to its staging pose; sent by way of two
    via-points a metre to either side, it passes each (within VIA_REACHED), first the one,
    then the other, and waits at its pose as before."""
    direct, path = stage_by([])
    assert direct is not None and np.max(np.abs(path[:, 1])) < 0.3
    vias = [[1.0, 1.0, 0.0], [2.0, -1.0, 0.0]]
    reached, path = stage_by(vias)
    assert reached is not None
    first = [int(np.argmax(np.hypot(*(path - np.array(v[:2])).T) <= VIA_REACHED + 0.02))
             for v in vias]
    assert all(np.min(np.hypot(*(path - np.array(v[:2])).T)) <= VIA_REACHED + 0.02
               for v in vias)
    assert 0 < first[0] < first[1]



class Dropped(list[str]):
    """The keys of the messages a callee dropped: its ``dropped(key, exc)`` callback."""

    def __call__(self, key: str, exc: ValueError) -> None:
        self.append(key)


def _row_on_loopback(n: int) -> tuple[SwarmConfig, checks.Bounds, KeySpace, ZenohSettings]:
    """A run of ``n`` modules m1, m2, … in a row 1 m apart, its bounds and key space, and zenoh
    settings on a free loopback port."""
    import socket

    c = SwarmConfig.model_validate({
        "swarm": "s", "controller": {"name": "docking"},
        "modules": [{"id": f"m{i + 1}", "x": -float(i), "y": 0} for i in range(n)]})
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    return c, checks.Bounds.of(c), KeySpace("s"), ZenohSettings(
        listen=[f"tcp/127.0.0.1:{port}"])


@contextlib.contextmanager
def _leader_and_follower(n: int, rejoin_timeout: float) -> Iterator[tuple[Any, ...]]:
    """Real zenoh on loopback for a row of ``n`` modules (:func:`_row_on_loopback`): the hub,
    a session for the leader m1 and one for its follower m2 with its Presence and
    ChainFollower → (config, bounds, keys, leader session, follower session, presence,
    follower)."""
    from artpark_protocol.runtime import Doorbell
    from artpark_protocol.transport import open_session
    from modules.chain_link import ChainFollower, Presence

    c, bounds, keys, z = _row_on_loopback(n)
    with (open_session(z, hub=True), open_session(z) as leader, open_session(z) as follower):
        presence = Presence(follower, keys, rejoin_timeout=rejoin_timeout)
        links = ChainFollower(follower, keys, bounds, Doorbell(),
                              StateCache(c.module_ids, me="m2"))
        yield c, bounds, keys, leader, follower, presence, links


def _motion_at_start(c: SwarmConfig, m: str, step: int) -> bytes:
    """Module ``m``'s motion of ``step``, standing where it started, its rear axle at 0.1 m/s."""
    from artpark_protocol.messages import Motion, encode

    q = [float(x) for x in c.module(m).q0()]
    return encode(Motion(swarm="s", module=m, step=step, sim_time=step * 0.05, q=q,
                         rear=[0.1, 0.0]))


def test_a_follower_wakes_for_and_keeps_its_leaders_motion_only():
    """Real zenoh on loopback: the hub's ChainFollower hears every module's motion key, but its
    bell rings, and its queue keeps, only the leader's; with no leader nothing rings."""
    import time

    from artpark_protocol.runtime import Doorbell, StopFlag
    from artpark_protocol.transport import open_session
    from modules.chain_link import ChainFollower

    c, bounds, keys, z = _row_on_loopback(3)

    def motion(m: str, step: int) -> bytes:
        return _motion_at_start(c, m, step)

    drops = Dropped()
    with open_session(z, hub=True) as hub, open_session(z) as client:
        bell = Doorbell()
        follower = ChainFollower(hub, keys, bounds, bell, StateCache(c.module_ids, me="m2"))
        pubs = {m: client.declare_publisher(keys.motion(m)) for m in ("m1", "m2")}
        follower.follow("m1")
        deadline = time.monotonic() + 10.0
        while not bell.wait(0.05):  # until the client knows of the hub's subscriptions
            assert time.monotonic() < deadline, "no ring within 10 s"
            pubs["m1"].put(motion("m1", 1))
        got = follower.wait(1, 5.0, StopFlag(), drops)
        assert got is not None and got.module == "m1" and got.step == 1
        follower.drain(drops)
        bell.wait(0.0)
        for step in (2, 3, 4):
            pubs["m2"].put(motion("m2", step))  # another module's: no ring, not kept
        assert not bell.wait(0.5)
        pubs["m1"].put(motion("m1", 5))
        assert bell.wait(5.0)
        got = follower.wait(5, 5.0, StopFlag(), drops)
        assert got is not None and got.module == "m1"
        assert follower.wait(3, 0.2, StopFlag(), drops) is None
        follower.follow(None)
        bell.wait(0.0)
        pubs["m1"].put(motion("m1", 6))
        assert not bell.wait(0.5)
    assert drops == []


def test_a_follower_drops_a_motion_its_leader_cannot_make_and_takes_the_honest_one():
    """Real zenoh on loopback. Forgeries on the leader's motion key for the step the follower
    waits for — the leader's P half a metre from its last state the Ticks brought, or its
    joint turned 0.3 rad in a step — are dropped as implausible, and the honest motion sent
    after them is the one the follower takes."""
    import time

    from artpark_protocol.messages import Motion, encode, kind_of
    from artpark_protocol.runtime import Doorbell, StopFlag
    from artpark_protocol.transport import open_session
    from modules.chain_link import ChainFollower

    c, bounds, keys, z = _row_on_loopback(2)
    cache = StateCache(c.module_ids, me="m2")
    q = [0.5, 0.2, 0.1, 0.0]  # where m1 stood at step 39, as the Tick said
    cache.take([ModuleState(swarm="s", module="m1", step=39, sim_time=39 * 0.05, q=q,
                            phase="driving", docked_to=None)])

    def motion(step: int, rear: list[float], at: list[float] = q) -> bytes:
        return encode(Motion(swarm="s", module="m1", step=step, sim_time=step * 0.05, q=at,
                             rear=rear))

    forged = [motion(40, [0.1, 0.0], at=[0.0, 0.2, 0.1, 0.0]),
              motion(40, [0.1, 0.0], at=[0.5, 0.2, 0.1, 0.3])]
    drops: list[tuple[str, str]] = []

    def dropped(key: str, exc: ValueError) -> None:
        drops.append((key, kind_of(exc)))

    with open_session(z, hub=True) as hub, open_session(z) as client:
        bell = Doorbell()
        follower = ChainFollower(hub, keys, bounds, bell, cache)
        follower.follow("m1")
        pub = client.declare_publisher(keys.motion("m1"))
        deadline = time.monotonic() + 10.0
        while not bell.wait(0.05):  # until the client knows of the hub's subscription
            assert time.monotonic() < deadline, "no ring within 10 s"
            pub.put(motion(38, [0.0, 0.0]))  # a step gone by: let go, not dropped
        for payload in forged:
            pub.put(payload)
        pub.put(motion(40, [0.2, 0.5]))
        got = follower.wait(40, 5.0, StopFlag(), dropped)
    assert got is not None and got.rear == [0.2, 0.5] and got.q == q
    assert drops == [(keys.motion("m1"), checks.IMPLAUSIBLE)] * len(forged)


def test_a_flood_of_motions_cannot_freeze_a_module():
    """Real zenoh on loopback, the follower on a client session as in a module. Nobody takes
    the follower's messages (a module waiting while the clock holds), and another module then
    its leader flood their motion keys, 4 × the follower's queue each: a Tick sent after them
    still reaches the module's clock subscriber, and the leader's honest motion after the flood
    is taken. (With every module's motion in a FIFO channel, the full channel blocked zenoh's
    thread, and the Tick never came.)"""
    import time

    import zenoh

    from artpark_protocol.messages import Tick, encode
    from artpark_protocol.runtime import Doorbell, StopFlag
    from artpark_protocol.transport import open_session
    from modules.chain_link import FIFO, ChainFollower

    c, bounds, keys, z = _row_on_loopback(3)

    def motion(m: str, step: int) -> bytes:
        return _motion_at_start(c, m, step)

    tick = encode(Tick(swarm="s", module="coordinator", step=1, sim_time=0.05))
    with (open_session(z, hub=True), open_session(z) as module,
          open_session(z) as flooder):
        bell = Doorbell()
        follower = ChainFollower(module, keys, bounds, bell, StateCache(c.module_ids, me="m2"))
        follower.follow("m1")
        clock = module.declare_subscriber(keys.clock, zenoh.handlers.FifoChannel(16))
        block = zenoh.CongestionControl.BLOCK
        pubs = {m: flooder.declare_publisher(keys.motion(m), congestion_control=block)
                for m in ("m1", "m3")}
        pub_clock = flooder.declare_publisher(keys.clock, congestion_control=block)
        deadline = time.monotonic() + 10.0
        while not bell.wait(0.05):  # until the flooder knows of the module's subscription
            assert time.monotonic() < deadline, "no ring within 10 s"
            pubs["m1"].put(motion("m1", 1))
        for m in ("m3", "m1"):
            for step in range(2, 2 + 4 * FIFO):
                pubs[m].put(motion(m, step))
        pub_clock.put(tick)
        deadline = time.monotonic() + 5.0
        while (got_tick := clock.try_recv()) is None:
            assert time.monotonic() < deadline, "the Tick did not come within 5 s: frozen"
            time.sleep(0.01)
        assert got_tick.payload.to_bytes() == tick
        honest = 2 + 4 * FIFO
        assert honest <= bounds.max_steps
        pubs["m1"].put(motion("m1", honest))
        got = follower.wait(honest, 5.0, StopFlag(), lambda key, exc: None)
    assert got is not None and got.module == "m1" and got.step == honest


def test_a_leaders_motion_sent_before_its_follower_follows_is_kept():
    """Real zenoh on loopback. A leader's first motion of a drive may come before its follower
    has taken the Tick that makes it follow: it is kept until then (not let go on arrival)."""
    import time

    import zenoh

    from artpark_protocol.messages import Motion, Tick, encode
    from artpark_protocol.runtime import Doorbell, StopFlag
    from artpark_protocol.transport import open_session
    from modules.chain_link import ChainFollower

    c, bounds, keys, z = _row_on_loopback(2)
    q = [float(x) for x in c.module("m1").q0()]
    tick = encode(Tick(swarm="s", module="coordinator", step=1, sim_time=0.05))
    with (open_session(z, hub=True), open_session(z) as module, open_session(z) as leader):
        follower = ChainFollower(module, keys, bounds, Doorbell(),
                                 StateCache(c.module_ids, me="m2"))
        clock = module.declare_subscriber(keys.clock, zenoh.handlers.FifoChannel(64))
        pub_motion = leader.declare_publisher(keys.motion("m1"))
        pub_clock = leader.declare_publisher(keys.clock)
        deadline = time.monotonic() + 10.0
        while clock.try_recv() is None:  # until the leader knows of the module's subscriptions
            assert time.monotonic() < deadline, "no tick within 10 s"
            pub_clock.put(tick)
            time.sleep(0.05)
        pub_motion.put(encode(Motion(swarm="s", module="m1", step=1, sim_time=0.05, q=q,
                                     rear=[0.1, 0.0])))
        marker = encode(Tick(swarm="s", module="coordinator", step=2, sim_time=0.1))
        pub_clock.put(marker)  # (after the motion, on the same session: here once it is)
        while (sample := clock.try_recv()) is None or sample.payload.to_bytes() != marker:
            assert time.monotonic() < deadline, "no marker after the motion within 10 s"
            time.sleep(0.01)
        follower.follow("m1")  # the Tick of the drive's first step taken
        got = follower.wait(1, 2.0, StopFlag(), lambda key, exc: None)
    assert got is not None and got.module == "m1" and got.step == 1


def test_a_restarted_follower_gets_its_leaders_last_motions_and_waits_while_it_is_away():
    """Real zenoh on loopback. A module serves its last HISTORY motions (the oldest let go);
    a restarted follower gets them all, by step. Presence follows the liveliness tokens: the
    leader gone, a module behind it keeps waiting for its motion past the usual timeout, and
    takes the one that comes a second later; the leader back, it is no longer away."""
    import threading
    import time

    from artpark_protocol.runtime import Doorbell, StopFlag
    from artpark_protocol.transport import open_session
    from modules.chain_link import HISTORY, ChainFollower, MotionHistory, Presence, leader_motions

    c, bounds, keys, z = _row_on_loopback(3)
    dropped = Dropped()

    with (open_session(z, hub=True), open_session(z) as leader, open_session(z) as follower):
        history = MotionHistory(leader, keys, "m1")
        for step in range(1, HISTORY + 5):
            history.keep(_motion_at_start(c, "m1", step))
        server = threading.Thread(target=lambda: [history.serve() or time.sleep(0.01)
                                                  for _ in range(300)], daemon=True)
        server.start()  # (the leader's main loop serves the queries)
        deadline = time.monotonic() + 10.0
        while not (got := leader_motions(follower, keys, "m1", bounds, dropped, timeout=0.5)):
            assert time.monotonic() < deadline, "no history within 10 s"
        assert sorted(got) == list(range(5, HISTORY + 5))
        assert all(m.module == "m1" and m.step == k for k, m in got.items())

        presence = Presence(follower, keys, rejoin_timeout=5.0)
        token = leader.liveliness().declare_token(keys.alive("m1"))
        while "m1" not in presence.left_at:  # (its leave: a sample of the tokens' key)
            token.undeclare()
            assert time.monotonic() < deadline + 10.0, "the leader's leave never seen"
            time.sleep(0.05)
            if "m1" not in presence.left_at:
                token = leader.liveliness().declare_token(keys.alive("m1"))
        assert presence.away_ahead(["m1", "m2"])
        assert not presence.away_ahead(["m2", "m3"])  # (never seen gone: not away)
        links = ChainFollower(follower, keys, bounds, Doorbell(),
                              StateCache(c.module_ids, me="m2"))
        links.follow("m1")
        pub = leader.declare_publisher(keys.motion("m1"))
        taken = threading.Event()

        def late() -> None:  # a second after the wait began, until it is taken
            time.sleep(1.0)
            while not taken.wait(0.05):
                pub.put(_motion_at_start(c, "m1", 30))

        sender = threading.Thread(target=late, daemon=True)
        sender.start()
        t0 = time.monotonic()
        m = links.wait(30, 0.2, StopFlag(), dropped, held=lambda: presence.away_ahead(["m1"]))
        taken.set()
        assert m is not None and m.step == 30 and time.monotonic() - t0 >= 0.9
        token = leader.liveliness().declare_token(keys.alive("m1"))
        while presence.away_ahead(["m1"]):
            assert time.monotonic() < deadline + 20.0, "the leader's return never seen"
            time.sleep(0.01)
        sender.join()
        server.join()
        token.undeclare()
    assert dropped == []


def test_a_restarted_follower_waits_for_its_leader_lost_with_it_and_for_its_next_motions():
    """Real zenoh on loopback. A follower restarted at step 10 while its leader, lost too, is
    not yet back: it waits for the leader's token, gets its history (steps 1–10), and — the
    coordinator at step 12, the leader still waiting for a module ahead of it — waits for its
    motions of steps 11 and 12 as they come, a second later. A leader that never comes is
    waited for only ``rejoin_timeout``: then neither motions nor presence."""
    import threading
    import time

    from artpark_protocol.runtime import StopFlag
    from modules.chain_link import MotionHistory, Presence, leader_lead

    dropped = Dropped()
    with _leader_and_follower(3, 20.0) as (c, bounds, keys, leader, follower, presence, links):
        done = threading.Event()
        back: list[float] = []

        def leader_comes_back() -> None:
            time.sleep(0.5)
            history = MotionHistory(leader, keys, "m1")
            for step in range(1, 11):
                history.keep(_motion_at_start(c, "m1", step))
            token = leader.liveliness().declare_token(keys.alive("m1"))
            back.append(time.monotonic())
            pub = leader.declare_publisher(keys.motion("m1"))
            while not done.wait(0.02):
                history.serve()
                if time.monotonic() - back[0] > 1.0:  # its module ahead is back: it steps on
                    pub.put(_motion_at_start(c, "m1", 11))
                    pub.put(_motion_at_start(c, "m1", 12))
            token.undeclare()

        server = threading.Thread(target=leader_comes_back, daemon=True)
        server.start()
        t0 = time.monotonic()
        try:
            lead, there = leader_lead(follower, keys, links, presence, "m1", 10, 12, bounds,
                                      dropped, 0.2, StopFlag())
        finally:
            done.set()
            server.join()
        assert there and sorted(lead) == list(range(1, 13))
        assert all(m.module == "m1" and m.step == k for k, m in lead.items())
        assert back and back[0] - t0 >= 0.4 and time.monotonic() - back[0] >= 0.9

        gone = Presence(follower, keys, rejoin_timeout=0.5)
        t0 = time.monotonic()
        lead, there = leader_lead(follower, keys, links, gone, "m3", 10, 12, bounds, dropped,
                                  0.2, StopFlag())
        assert not there and lead == {} and time.monotonic() - t0 >= 0.5
    assert dropped == []


def test_a_follower_waits_for_a_leader_there_but_late_and_stands_at_once_when_it_says_none():
    """Real zenoh on loopback. A leader whose token is there but whose motion is late (a hung
    process, not yet killed) is waited for beyond the follower's usual time, its motion taken
    when it comes (0.6 s late, the usual time 0.2 s). A leader that made its step without a
    motion says so in its history (a Motion without ``rear``): the follower hears it at its
    first ask, well before its usual time is over, and stands. Without the hold, the late
    motion is given up after the usual time."""
    import threading
    import time

    from artpark_protocol.messages import Motion, encode
    from artpark_protocol.runtime import StopFlag
    from modules.chain_link import MotionHistory

    dropped = Dropped()
    with _leader_and_follower(2, 0.0) as (c, bounds, keys, leader, follower, presence, links):
        links.follow("m1")
        history = MotionHistory(leader, keys, "m1")
        token = leader.liveliness().declare_token(keys.alive("m1"))
        pub = leader.declare_publisher(keys.motion("m1"))
        assert presence.wait_present("m1", 5.0, StopFlag())
        done, sent = threading.Event(), threading.Event()

        def leader_loop(late_step: int, late: float) -> None:
            t0 = time.monotonic()
            while not done.wait(0.01):
                history.serve()
                if not sent.is_set() and time.monotonic() - t0 > late:
                    pub.put(_motion_at_start(c, "m1", late_step))
                    sent.set()

        def wait_served(step: int, timeout: float, late_step: int, late: float
                        ) -> tuple[Motion | None, float]:
            """The follower's wait for ``step``, held while m1 is there (up to 3 s), the
            leader serving its history meanwhile and sending ``late_step``'s motion ``late``
            s after the start; → (what it got, the wall seconds it waited)."""
            until = time.monotonic() + 3.0
            done.clear()
            server = threading.Thread(target=leader_loop, args=(late_step, late), daemon=True)
            server.start()
            try:
                t0 = time.monotonic()
                got = links.wait(step, timeout, StopFlag(), dropped,
                                 held=lambda: presence.there_until("m1", until))
                return got, time.monotonic() - t0
            finally:
                done.set()
                server.join()

        motion, waited = wait_served(5, 0.2, 5, 0.6)
        assert motion is not None and motion.step == 5 and motion.rear == [0.1, 0.0]
        assert 0.55 <= waited < 2.0

        q = [float(x) for x in c.module("m1").q0()]
        history.still(lambda: encode(Motion(swarm="s", module="m1", step=6, sim_time=0.3,
                                            q=q, rear=None)))
        motion, waited = wait_served(6, 0.4, 99, 1e9)
        assert motion is not None and motion.step == 6 and motion.rear is None
        assert waited < 0.4  # asked at a quarter of the usual time, not waited out

        t0 = time.monotonic()
        assert links.wait(7, 0.2, StopFlag(), dropped) is None  # no hold: given up
        assert 0.2 <= time.monotonic() - t0 < 1.5
        token.undeclare()
    assert dropped == []
