"""The coordinator's pure parts: chain planning and the bookkeeping of an assembly."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from artpark_core.controllers.docking import DockingTuning, can_enter_final
from artpark_core.kinematics import docking_target, rear_heading, slot_poses, state_in_frame
from artpark_core.robot import RobotParams
from artpark_protocol.checks import Bounds
from artpark_protocol.config import StagingSettings, SwarmConfig
from artpark_protocol.messages import Assignment, ModuleState, Rejected
from coordinator.assembly import (
    ROUTE_CLEAR,
    ROUTE_PAST,
    ROUTE_SIDE,
    ROUTE_WIDTH,
    _crosses,
    chain_travel,
    plan_chain,
    route_round,
    staging_poses,
)
from coordinator.chain import AT_ONCE_ANGLE, ChainBuilder
from coordinator.gate import StateGate

# ---------------------------------------------------------------------------------------------
# chain planning


def config(modules: list[dict], **over: object) -> SwarmConfig:
    """A config of ``modules``; the bookkeeping tests assemble sequentially unless told."""
    over.setdefault("assembly", {"strategy": "sequential"})
    return SwarmConfig.model_validate({"swarm": "s", "modules": modules,
                                       "controller": {"name": "paper"}, **over})


def q0s(c: SwarmConfig) -> dict[str, np.ndarray]:
    return {m: np.asarray(c.module(m).q0()) for m in c.module_ids}


def test_slots_are_docking_targets_of_a_straight_chain():
    p = RobotParams()
    head = np.array([1.0, 2.0, 0.5, 0.3])
    slots = slot_poses(head, 3, p, p)
    assert np.allclose(slots[0], docking_target(head, p, p))
    assert slots[0][2] == pytest.approx(float(rear_heading(head)))
    step = np.hypot(*(slots[2][:2] - slots[1][:2]))
    assert step == pytest.approx(p.front_coupler + p.l1 + p.l2 + p.rear_coupler)


def test_modules_already_in_a_line_keep_their_places():
    p = RobotParams()
    pitch = p.front_coupler + p.l1 + p.l2 + p.rear_coupler
    # config order scrambled; the geometry says a <- c <- b <- d
    mods = [{"id": "b", "x": -2 * pitch, "y": 0.01}, {"id": "d", "x": -3 * pitch, "y": 0},
            {"id": "a", "x": 0, "y": 0}, {"id": "c", "x": -pitch, "y": -0.01}]
    c = config(mods)
    robots = {m: c.robot_for(m) for m in c.module_ids}
    chain = plan_chain(c.module_ids, q0s(c), robots, c.robot, "auto", "auto")
    assert chain == ["a", "c", "b", "d"]
    assert plan_chain(c.module_ids, q0s(c), robots, c.robot, "a", "auto") == chain
    assert plan_chain(c.module_ids, q0s(c), robots, c.robot, "a", ["a", "b", "c", "d"]) == [
        "a", "b", "c", "d"]


@pytest.mark.parametrize("seed", range(5))
def test_auto_order_is_the_least_travel_of_all_orders(seed):
    rng = np.random.default_rng(seed)
    mods = [{"id": f"m{i}", "x": float(x), "y": float(y), "psi_deg": float(h)}
            for i, (x, y, h) in enumerate(zip(rng.uniform(-4, 1, 5), rng.uniform(-2, 2, 5),
                                              rng.uniform(-180, 180, 5), strict=True))]
    c = config(mods)
    robots = {m: c.robot_for(m) for m in c.module_ids}
    q0 = q0s(c)
    best = plan_chain(c.module_ids, q0, robots, c.robot, "m0", "auto")
    brute = min(chain_travel(["m0", *perm], q0, robots, c.robot)
                for perm in itertools.permutations(c.module_ids[1:]))
    assert chain_travel(best, q0, robots, c.robot) == pytest.approx(brute)
    auto = plan_chain(c.module_ids, q0, robots, c.robot, "auto", "auto")
    assert chain_travel(auto, q0, robots, c.robot) <= chain_travel(best, q0, robots, c.robot)


# ---------------------------------------------------------------------------------------------
# the coordinator's bookkeeping


def state(mid: str, q: np.ndarray, phase: str = "idle", docked_to: str | None = None,
          step: int = 0) -> ModuleState:
    return ModuleState(swarm="s", module=mid, step=step, sim_time=step * 0.05,
                       q=[float(x) for x in q], phase=phase, docked_to=docked_to)


def assigns(actions) -> list[tuple[str, str, str | None]]:
    return [(a.module, a.task, a.leader) for a in actions if a.kind == "assign"]


def test_followers_are_sent_only_behind_a_stationary_leader():
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0},
                {"id": "m3", "x": -2, "y": 0}])
    b = ChainBuilder(c, ["m1", "m2", "m3"])
    q = q0s(c)
    first = b.step(0, 0.0, {m: state(m, q[m]) for m in q})
    assert assigns(first) == [("m1", "hold", None), ("m2", "dock", "m1")]
    p = c.robot
    target = docking_target(q["m1"], p, p)
    near = np.array([target[0] - 0.002, target[1], target[2], 0.0])
    # m2 claims docked but the truth says 2 mm: confirmed; now m3 may go
    nxt = b.step(1, 0.05, {"m1": state("m1", q["m1"]), "m2": state("m2", near, "docked", "m1"),
                           "m3": state("m3", q["m3"])})
    assert assigns(nxt) == [("m3", "dock", "m2")]
    assert b.links == [("m2", "m1")] and not b.complete
    ev = [a for a in nxt if a.kind == "event" and a.event == "docked"][0]
    assert ev.data["position_error"] == pytest.approx(0.002)


def test_sequential_stages_a_follower_from_across_and_sends_idle_modules_out_of_its_way():
    """m2 starts behind the head but 2 m across: it stages first (docking from there it would
    come alongside the chain). m3, idle until its turn, stands on m2's way in from its staging
    pose to its slot: it is sent to its own staging pose at once; m4, idle far off, is not."""
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1.0, "y": 2.0},
                {"id": "m3", "x": 0, "y": 0}, {"id": "m4", "x": -3.0, "y": -3.0}])
    probe = ChainBuilder(c, ["m1", "m2", "m3", "m4"])
    mid = (np.asarray(probe.staging["m2"][:2]) + np.asarray(probe.slots["m2"][:2])) / 2
    q = {**q0s(c), "m3": np.array([*mid, np.pi / 2, 0.0])}  # across m2's way in
    b = ChainBuilder(c, ["m1", "m2", "m3", "m4"])
    first = b.step(0, 0.0, {m: state(m, q[m]) for m in q})
    assert assigns(first) == [("m1", "hold", None), ("m2", "stage", "m1"), ("m3", "stage", "m2")]
    assert any(a.kind == "event" and a.text.startswith("m3 makes way for m2") for a in first)
    # m2 waits at its staging pose: it docks; m3, already staged, is not sent again, m4 stays
    at = np.array([*b.staging["m2"][:2], b.staging["m2"][2], 0.0])
    nxt = b.step(1, 0.05, {"m1": state("m1", q["m1"]), "m2": state("m2", at, "waiting"),
                           "m3": state("m3", q["m3"], "staging"), "m4": state("m4", q["m4"])})
    assert assigns(nxt) == [("m2", "dock", "m1")]


def cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def test_the_heads_follower_docks_at_once_only_from_behind_its_slot_near_the_line():
    """Behind its slot and within AT_ONCE_ANGLE of the chain's line it comes straight in;
    farther out to the side, or ahead of its slot, it stages first."""
    def first_task(dx: float, dy: float) -> str:
        c0 = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -2, "y": 0}])
        slot = ChainBuilder(c0, ["m1", "m2"]).slots["m2"]
        assert slot[1:] == pytest.approx([0.0, 0.0])  # the chain's line is the x axis
        c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": slot[0] + dx, "y": dy}],
                   assembly={"strategy": "parallel"})
        b = ChainBuilder(c, ["m1", "m2"])
        q = q0s(c)
        return {m: task for m, task, _ in assigns(b.step(0, 0.0, {m: state(m, q[m])
                                                                   for m in q}))}["m2"]

    edge = math.tan(AT_ONCE_ANGLE)
    assert first_task(-1.0, 0.0) == "dock"  # straight behind
    assert first_task(-1.0, 0.95 * edge) == "dock"
    assert first_task(-1.0, -0.95 * edge) == "dock"
    assert first_task(-1.0, 1.05 * edge) == "stage"  # too far across
    assert first_task(-0.5, -1.05 * 0.5 * edge) == "stage"
    assert first_task(0.5, 0.0) == "stage"  # ahead of its slot
    assert first_task(-0.2, 0.0) == "stage"  # not yet behind it


def test_parallel_sends_every_follower_at_once_and_docks_each_behind_a_standing_leader():
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 1},
                {"id": "m3", "x": -2, "y": -1}, {"id": "m4", "x": -3, "y": 0}],
               assembly={"strategy": "parallel"})
    b = ChainBuilder(c, ["m1", "m2", "m3", "m4"])
    q = q0s(c)
    first = b.step(0, 0.0, {m: state(m, q[m]) for m in q})
    assert assigns(first) == [("m1", "hold", None), ("m2", "dock", "m1"),
                              ("m3", "stage", "m2"), ("m4", "stage", "m3")]
    ranks = {a.module: a.rank for a in first if a.kind == "assign"}
    assert ranks == {"m1": 0, "m2": 1, "m3": 2, "m4": 3}
    st = {a.module: np.array(a.pose) for a in first if a.kind == "assign" and a.task == "stage"}
    slots = slot_poses(q["m1"], 3, c.robot, c.robot)
    back, side = c.assembly.staging.back, c.assembly.staging.side
    for j, m in ((1, "m3"), (2, "m4")):
        d = st[m][:2] - slots[j][:2]
        heading = np.array([np.cos(slots[j][2]), np.sin(slots[j][2])])
        assert d @ heading == pytest.approx(-back)  # behind its slot
        assert abs(cross(heading, d)) == pytest.approx(side)  # beside it
    # the two wait on opposite sides of the chain's line
    x_axis = np.array([1.0, 0.0])
    assert np.sign(cross(x_axis, st["m3"][:2] - slots[1][:2])) != np.sign(
        cross(x_axis, st["m4"][:2] - slots[2][:2]))
    # nothing new while they stage and wait: their leaders do not stand yet
    assert assigns(b.step(1, 0.05, {m: state(m, q[m], "staging", step=1) for m in q})) == []
    assert assigns(b.step(2, 0.1, {m: state(m, q[m], "waiting", step=2) for m in q})) == []
    # once m2 is confirmed, m3 (waiting) and only m3 is sent to dock
    target = docking_target(q["m1"], c.robot, c.robot)
    at = np.array([target[0], target[1], target[2], 0.0])
    nxt = b.step(4, 0.2, {"m1": state("m1", q["m1"], step=4),
                          "m2": state("m2", at, "docked", "m1", step=4),
                          "m3": state("m3", q["m3"], "waiting", step=4),
                          "m4": state("m4", q["m4"], "waiting", step=4)})
    assert assigns(nxt) == [("m3", "dock", "m2")]
    assert b.behind_slot("m3") is False  # it waits where it started, not behind the slot
    staged = np.array([*st["m4"], 0.0])  # m4 at its staging pose is behind its slot
    b.last["m4"] = state("m4", staged, "staging", step=4)
    assert b.behind_slot("m4")


@pytest.mark.parametrize("drift", [-0.08, 0.0, 0.08])
def test_the_default_staging_pose_is_where_the_docking_controller_comes_straight_in(drift):
    """From its staging pose a follower enters the docking law's straight final stage at once
    (no reverse, no loop) — on either side, and with the chain 8 cm off the predicted line;
    the old default (back 0.9, side 0.45, heading along the slot) is outside that cone."""
    st = StagingSettings()
    p = RobotParams()
    slots = slot_poses(np.array([0.5, -1.0, 2.0, 0.0]), 4, p, p)
    toe = np.radians(st.toe_deg)
    tuning = DockingTuning()
    for pose, slot in zip(staging_poses(slots, st.back, st.side, toe), slots, strict=True):
        local = state_in_frame(np.array([*pose, 0.0]), slot)
        assert np.sign(local[2]) == -np.sign(local[1])  # turned in, towards the line
        local[1] += drift
        assert can_enter_final(local, tuning), local
    for pose, slot in zip(staging_poses(slots, 0.9, 0.45), slots, strict=True):
        assert not can_enter_final(state_in_frame(np.array([*pose, 0.0]), slot), tuning)


def test_each_link_lays_the_slots_behind_it_from_where_its_tail_stands():
    """m2 docks 0.8° off the straight line (within tolerance): m3's slot becomes m2's true
    docking target, and the staging poses behind move with the bend; m4, on its way, keeps the
    pose it was sent to (sent anew it turned about: DESIGN §5) — the moved one is what a
    re-staging sends it to —, m3, waiting, is sent to dock."""
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 1},
                {"id": "m3", "x": -2, "y": -1}, {"id": "m4", "x": -3, "y": 0}],
               assembly={"strategy": "parallel", "staging": {"reached": 0.005}})
    b = ChainBuilder(c, ["m1", "m2", "m3", "m4"])
    q = q0s(c)
    b.step(0, 0.0, {m: state(m, q[m]) for m in q})
    predicted, staged = dict(b.slots), dict(b.staging)
    target = docking_target(q["m1"], c.robot, c.robot)
    bent = np.array([target[0], target[1], target[2] + np.radians(0.8), 0.0])
    out = b.step(4, 0.2, {"m1": state("m1", q["m1"], step=4),
                          "m2": state("m2", bent, "docked", "m1", step=4),
                          "m3": state("m3", q["m3"], "waiting", step=4),
                          "m4": state("m4", q["m4"], "staging", step=4)})
    assert "m2" in b.confirmed
    assert np.allclose(b.slots["m3"], docking_target(bent, c.robot, c.robot))
    assert not np.allclose(b.slots["m3"], predicted["m3"])
    assert np.allclose(b.slots["m2"], predicted["m2"])  # the link made keeps its slot
    assert assigns(out) == [("m3", "dock", "m2")]
    for m in ("m3", "m4"):  # each keeps its side of the line, moved by the bend alone
        assert 0.001 < np.hypot(*np.subtract(b.staging[m][:2], staged[m][:2])) < 0.05


def test_a_builder_that_takes_over_lays_the_slots_behind_the_chain_as_it_stands():
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 1},
                {"id": "m3", "x": -2, "y": -1}], assembly={"strategy": "parallel"})
    done = ChainBuilder(c, ["m1", "m2", "m3"])
    q = q0s(c)
    target = docking_target(q["m1"], c.robot, c.robot)
    bent = np.array([target[0], target[1], target[2] + np.radians(0.8), np.radians(2.0)])
    done.step(0, 0.0, {m: state(m, q[m]) for m in q})
    done.step(1, 0.05, {"m1": state("m1", q["m1"], step=1),
                        "m2": state("m2", bent, "docked", "m1", step=1),
                        "m3": state("m3", q["m3"], "waiting", step=1)})
    b = ChainBuilder(c, ["m1", "m2", "m3"])  # what a take-over builds, then fills
    b.confirmed = dict(done.confirmed)
    b.last = dict(done.last)
    assert not np.allclose(b.slots["m3"], done.slots["m3"])  # laid from the head alone
    b.lay_out()
    assert np.allclose(b.slots["m3"], docking_target(bent, c.robot, c.robot))
    assert np.allclose(b.staging["m3"], done.staging["m3"])


def test_a_false_docking_claim_is_a_fault_not_a_link():
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0}])
    b = ChainBuilder(c, ["m1", "m2"])
    q = q0s(c)
    b.step(0, 0.0, {m: state(m, q[m]) for m in q})
    acts = b.step(1, 0.05, {"m1": state("m1", q["m1"]), "m2": state("m2", q["m2"], "docked",
                                                                     "m1")})
    assert not b.links and [f.kind for f in b.faults] == ["rejected"]
    assert any(a.kind == "event" and a.event == "fault" for a in acts)
    b.step(2, 0.1, {"m1": state("m1", q["m1"]), "m2": state("m2", q["m2"], "docked", "m1")})
    assert len(b.faults) == 1  # reported once


def test_a_module_leaving_is_a_fault_and_once_given_up_the_rest_is_the_chain():
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0}])
    b = ChainBuilder(c, ["m1", "m2"])
    acts = b.fault("m2", 1.0, "left", "m2 left")
    assert [a.event for a in acts] == ["left", "fault"]
    assert not b.broken and not b.complete  # its place is kept until it is given up
    r = b.result(21, 1.0, "fault")
    assert r.assembled is False and r.lost == ["m2"]
    assert [f.model_dump() for f in r.faults] == [{"module": "m2", "sim_time": 1.0, "kind": "left"}]
    assert set(r.modules) == {"m1", "m2"} and r.chain == ["m1"]
    b.lose("m2", 1.0, "left")
    assert b.order == ["m1"] and b.complete and not b.broken
    r = b.result(21, 1.0, "assembled")
    assert r.assembled and r.chain == ["m1"] and r.lost == ["m2"]


def test_the_result_reports_confirmed_docks_from_the_truth():
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0}])
    b = ChainBuilder(c, ["m1", "m2"])
    q = q0s(c)
    b.step(0, 0.0, {m: state(m, q[m]) for m in q})
    p = c.robot
    at = docking_target(q["m1"], p, p)
    docked = np.array([at[0], at[1] + 0.001, at[2], 0.0])
    b.step(1, 0.05, {"m1": state("m1", q["m1"]), "m2": state("m2", docked, "docked", "m1")})
    r = b.result(2, 0.1, "assembled")
    assert r.assembled and r.chain == ["m1", "m2"]
    assert r.docks[0].follower == "m2" and r.docks[0].position_error == pytest.approx(0.001)
    assert r.modules["m2"].docked_to == "m1" and r.modules["m2"].dock_time == 0.05
    # the couplers meet (to the 1 mm offset)
    gap = np.hypot(*(np.array(r.modules["m2"].front_coupler)
                     - np.array(r.modules["m1"].rear_coupler)))
    assert gap == pytest.approx(0.001)


def test_the_final_heading_is_wrapped_though_the_plants_is_continuous():
    """A module that turned about twice reports its heading 4π on; the result says where it
    points, in (−π, π]."""
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0}])
    b = ChainBuilder(c, ["m1", "m2"])
    q = q0s(c)
    turned = q["m2"] + np.array([0.0, 0.0, 4 * math.pi - 0.5, 0.0])
    b.step(0, 0.0, {"m1": state("m1", q["m1"]), "m2": state("m2", turned)})
    r = b.result(1, 0.05, "timeout")
    assert r.modules["m2"].final is not None
    assert r.modules["m2"].final.psi == pytest.approx(float(q["m2"][2]) - 0.5)
    assert -math.pi < r.modules["m2"].final.psi <= math.pi


def test_a_new_contact_is_one_collision_event_and_record_until_it_ends():
    """m3 (idle, not in the chain's allowed pairs) sits on m2's path: every step it overlaps is
    contact, but only the first step of each contact spell is a collision."""
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0},
                {"id": "m3", "x": -2, "y": 0}])
    b = ChainBuilder(c, ["m1", "m2", "m3"])
    q = q0s(c)
    assert not [a for a in b.step(0, 0.0, {m: state(m, q[m]) for m in q})
                if a.event == "collision"]
    hit = np.array([-1.0, 0.06, 0.0, 0.0])  # m3's front 4 cm into m2's side
    events = []
    for k, y in enumerate([0.06, 0.07, 0.5, 0.08]):
        hit[1] = y
        acts = b.step(k + 1, 0.05 * (k + 1), {"m1": state("m1", q["m1"]),
                                              "m2": state("m2", q["m2"], "docking"),
                                              "m3": state("m3", hit)})
        events += [a for a in acts if a.kind == "event" and a.event == "collision"]
    assert [(e.data["a"], e.data["b"], e.data["sim_time"]) for e in events] == [
        ("m2", "m3", 0.05), ("m2", "m3", 0.2)]
    assert events[0].data["depth"] == pytest.approx(0.04)
    assert events[0].data["where"] == pytest.approx([-1.03, 0.03])  # the front boxes' overlap
    r = b.result(5, 0.2, "timeout")
    assert [(x.a, x.b, x.sim_time) for x in r.collisions] == [("m2", "m3", 0.05),
                                                               ("m2", "m3", 0.2)]
    assert r.collisions[1].depth == pytest.approx(0.02)


def test_a_follower_at_its_leader_is_exempt_only_as_that_pair():
    """With an overhang that makes docked bodies overlap, docking m2 to m1 is the coupling,
    not a collision; m3 placed the same way behind m2 before it is sent is one."""
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0},
                {"id": "m3", "x": -3, "y": 0}], robot={"overhang": 0.07})
    b = ChainBuilder(c, ["m1", "m2", "m3"])
    p = c.robot
    q = q0s(c)
    b.step(0, 0.0, {m: state(m, q[m]) for m in q})  # m2 is sent to m1
    at1 = docking_target(q["m1"], p, p)
    m2 = np.array([at1[0], at1[1], at1[2], 0.0])
    at2 = docking_target(m2, p, p)
    m3 = np.array([at2[0], at2[1], at2[2], 0.0])
    acts = b.step(1, 0.05, {"m1": state("m1", q["m1"]), "m2": state("m2", m2, "docking"),
                            "m3": state("m3", m3)})
    assert [(a.data["a"], a.data["b"]) for a in acts if a.event == "collision"] == [("m2", "m3")]
    assert b.allowed_pairs() == [("m2", "m1")]




# ---------------------------------------------------------------------------------------------
# which states count


def test_a_forged_state_cannot_teleport_a_module_onto_its_target():
    """The coordinator confirmed a forged 'docked at the target' state; now a state counts only
    if the module can have got there from the state last used of it."""
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0}])
    gate, b = StateGate(Bounds.of(c)), ChainBuilder(c, ["m1", "m2"])
    q = q0s(c)
    got: dict[str, ModuleState] = {}
    for m in q:
        gate.take(0, state(m, q[m]), got, b.last)
    b.step(0, 0.0, got)
    at = docking_target(q["m1"], c.robot, c.robot)
    forged = state("m2", np.array([at[0], at[1], at[2], 0.0]), "docked", "m1", step=1)
    got = {}
    with pytest.raises(Rejected) as info:
        gate.take(1, forged, got, b.last)
    assert info.value.kind == "implausible_motion" and "m2" not in got
    moved = state("m2", q["m2"] + np.array([0.01, 0, 0, 0]), step=1)
    gate.take(1, moved, got, b.last)  # 1 cm in a step: fine
    gate.take(1, state("m1", q["m1"], step=1), got, b.last)
    assert not any(a.event == "docked" for a in b.step(1, 0.05, got) if a.kind == "event")
    assert b.last["m2"] == moved


def test_states_of_other_steps_wait_or_are_ignored_or_dropped():
    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0}])
    gate = StateGate(Bounds.of(c))
    q = q0s(c)
    previous = {m: state(m, q[m], step=3) for m in q}
    got: dict[str, ModuleState] = {}
    gate.take(4, state("m1", q["m1"], step=2), got, previous)  # stale: ignored
    ahead = state("m2", q["m2"], step=5)
    gate.take(4, ahead, got, previous)  # one step early (a forged tick): kept for step 5
    with pytest.raises(Rejected) as info:
        gate.take(4, state("m2", q["m2"], step=6), got, previous)
    assert info.value.kind == "future_step" and not got
    with pytest.raises(Rejected) as info:  # a second, different state of the step last used
        gate.take(4, state("m1", q["m1"] + np.array([0.001, 0, 0, 0]), step=3), got, previous)
    assert info.value.kind == "conflicting_state"
    gate.take(4, previous["m1"], got, previous)  # the same one again: harmless
    assert not got and gate.begin(5, got, previous) == [] and got == {"m2": ahead}
    assert gate.ahead == {}
    far = state("m1", q["m1"] + np.array([1.0, 0, 0, 0]), step=6)
    gate.take(5, far, got, previous)  # early, judged when its step comes
    dropped = gate.begin(6, got, previous)
    assert [(s.module, e.kind) for s, e in dropped] == [("m1", "implausible_motion")]


def test_a_docking_follower_without_headway_is_sent_back_to_its_staging_pose():
    from coordinator.chain import RESTAGE_AFTER

    c = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0}],
               assembly={"strategy": "parallel"})
    b = ChainBuilder(c, ["m1", "m2"])
    q = q0s(c)
    assert assigns(b.step(0, 0.0, {m: state(m, q[m]) for m in q})) == [
        ("m1", "hold", None), ("m2", "dock", "m1")]
    stuck = {"m1": state("m1", q["m1"], step=1), "m2": state("m2", q["m2"], "docking", step=1)}
    period = c.sim.control_period
    k, out = 1, []
    while not out:
        out = [a for a in b.step(k, k * period, stuck) if a.kind == "assign"]
        k += 1
    # first seen stuck at step 1: sent back RESTAGE_AFTER later (to the step)
    assert (k - 2) * period == pytest.approx(RESTAGE_AFTER, abs=period)
    assert assigns(out) == [("m2", "stage", "m1")]
    pose = next(a.pose for a in out if a.kind == "assign")
    assert pose == b.staging["m2"]
    # progress resets the clock: a follower that keeps closing in is left alone
    b2 = ChainBuilder(c, ["m1", "m2"])
    b2.step(0, 0.0, {m: state(m, q[m]) for m in q})
    for k in range(1, int(2 * RESTAGE_AFTER / period)):
        x = -1.0 + 0.6 * k * period / (2 * RESTAGE_AFTER)
        moving = {"m1": state("m1", q["m1"], step=k),
                  "m2": state("m2", np.array([x, 0.0, 0.0, 0.0]), "docking", step=k)}
        assert assigns(b2.step(k, k * period, moving)) == []


def test_parallel_in_parts_builds_the_last_part_behind_its_first_which_then_docks_towing_it():
    """Seven modules in two parts: m1 (head) ← m2 ← m3 ← m4, and m5 ← m6 ← m7 built at the
    same time behind m5, which waits on the chain's line part_gap behind its slot; once m4
    stands, m5 docks to it towing m6 and m7 (task follow)."""
    ids = [f"m{i}" for i in range(1, 8)]
    c = config([{"id": m, "x": -1.2 * i, "y": 0.0} for i, m in enumerate(ids)],
               assembly={"strategy": "parallel", "parts": 2})
    b = ChainBuilder(c, ids)
    assert b.part_starts() == [4] and b.trailers("m5") == ["m6", "m7"]
    assert b.part_head("m6") == "m5" and b.part_head("m4") is None
    q = q0s(c)
    first = b.step(0, 0.0, {m: state(m, q[m]) for m in q})
    sent = {a.module: np.array(a.pose) for a in first if a.kind == "assign" and a.task == "stage"}
    assert {"m3", "m4", "m5", "m6", "m7"} <= set(sent)
    slot5 = np.asarray(b.slots["m5"])
    heading = np.array([np.cos(slot5[2]), np.sin(slot5[2])])
    d = sent["m5"][:2] - slot5[:2]
    gap = c.assembly.part_gap
    assert d @ heading == pytest.approx(-gap) and abs(cross(heading, d)) < 1e-9  # on the line
    assert sent["m5"][2] == pytest.approx(slot5[2])
    # m6 stages for its slot behind m5 as m5 stands there: the slot moved back by part_gap
    back, side = c.assembly.staging.back, c.assembly.staging.side
    d6 = sent["m6"][:2] - (np.asarray(b.slots["m6"][:2]) - gap * heading)
    assert d6 @ heading == pytest.approx(-back) and abs(cross(heading, d6)) == pytest.approx(side)
    # m5 and m6 wait: m6 docks to m5 though m5's leader m4 does not stand yet
    at = {m: np.array([*sent[m], 0.0]) for m in sent}
    waiting = {m: state(m, at.get(m, q[m]), "waiting" if m in at else "holding", step=1)
               for m in ids}
    assert ("m6", "dock", "m5") in assigns(b.step(1, 0.05, waiting))
    # m6 docked behind m5 (confirmed on the truth), m7 waits: it docks to m6
    q6 = np.array([*docking_target(at["m5"], c.robot, c.robot), 0.0])
    waiting["m6"] = state("m6", q6, "docked", "m5", step=2)
    waiting = {m: s.model_copy(update={"step": 2, "sim_time": 0.1}) for m, s in waiting.items()}
    out = b.step(2, 0.1, waiting)
    assert ("m7", "dock", "m6") in assigns(out) and ("m6", "m5") in b.links
    assert not b.stationary("m6")  # docked, but not to the head yet
    # m2, m3, m4 dock in their slots one after another (m7 behind m6 meanwhile); once m4
    # stands, m5 docks to it, towing m6 and m7
    q7 = np.array([*docking_target(q6, c.robot, c.robot), 0.0])
    now = {"m1": q["m1"], "m5": at["m5"], "m6": q6, "m7": q7}
    phase = {"m1": ("holding", None), "m5": ("waiting", None), "m6": ("docked", "m5"),
             "m7": ("docked", "m6")}
    for m in ("m2", "m3", "m4"):
        now.setdefault(m, at.get(m, q[m]))
        phase.setdefault(m, ("waiting", None))
    lead_q, out = q["m1"], []
    for k, (m, lead) in enumerate((("m2", "m1"), ("m3", "m2"), ("m4", "m3")), 3):
        lead_q = np.array([*docking_target(lead_q, c.robot, c.robot), 0.0])
        now[m], phase[m] = lead_q, ("docked", lead)
        out = b.step(k, k * 0.05, {x: state(x, now[x], phase[x][0], phase[x][1], step=k)
                                   for x in ids})
        assert (m, lead) in b.links
    assert assigns(out) == [("m5", "dock", "m4"), ("m6", "follow", "m5"), ("m7", "follow", "m6")]
    assert any(a.kind == "event" and "towing m6, m7" in a.text for a in out)


def test_parts_auto_gives_one_part_per_four_followers_at_most_eight_and_only_in_parallel():
    def parts(n: int, **assembly: object) -> int:
        c = config([{"id": f"m{i}", "x": -1.2 * i, "y": 0.0} for i in range(n)],
                   assembly={"strategy": "parallel", **assembly})
        return c.assembly.parts_for(n)

    assert [parts(n) for n in (3, 5, 6, 9, 10, 16, 17, 18, 32, 33, 64)] == [
        1, 1, 2, 2, 3, 4, 4, 5, 8, 8, 8]
    assert parts(16, parts=3) == 3
    seq = config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0}])
    assert seq.assembly.parts_for(2) == 1  # sequential: one at a time, one part
    with pytest.raises(ValueError, match="parts 2 needs strategy parallel"):
        config([{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0}],
               assembly={"strategy": "sequential", "parts": 2})
    with pytest.raises(ValueError):
        parts(16, parts=9)


def test_a_part_docks_to_the_waiting_part_ahead_of_it_which_then_docks_towing_both():
    """Ten modules in three parts: m1 (head) ← m2 ← m3 ← m4, m5 ← m6 ← m7, m8 ← m9 ← m10. The
    last part, complete, docks to the second where it waits (m8 to m7, towing m9 and m10); the
    second does not set off while that docking lasts, and then docks to m4 towing all five."""
    ids = [f"m{i}" for i in range(1, 11)]
    c = config([{"id": m, "x": -1.2 * i, "y": 0.0} for i, m in enumerate(ids)],
               assembly={"strategy": "parallel", "parts": 3})
    b = ChainBuilder(c, ids)
    assert b.part_starts() == [4, 7] and b.trailers("m8") == ["m9", "m10"]
    b.start_linked([("m6", "m5"), ("m7", "m6"), ("m9", "m8"), ("m10", "m9")])
    q = q0s(c)
    first = b.step(0, 0.0, {m: state(m, q[m]) for m in q})
    sent = {a.module: np.array([*a.pose, 0.0]) for a in first
            if a.kind == "assign" and a.task == "stage"}
    assert {"m5", "m8"} <= set(sent)
    now = dict(q)
    for lead, f in (("m5", "m6"), ("m6", "m7"), ("m8", "m9"), ("m9", "m10")):
        now[lead] = sent.get(lead, now[lead])
        now[f] = np.array([*docking_target(now[lead], c.robot, c.robot), 0.0])
    docked = {"m6": "m5", "m7": "m6", "m9": "m8", "m10": "m9"}

    def states(k: int, phases: dict[str, str]) -> dict[str, ModuleState]:
        return {m: state(m, now[m], phases.get(m, "docked" if m in docked else "waiting"),
                         docked.get(m), step=k) for m in ids}

    # m8's part waits behind m5's, which waits too: m8 docks to m7 towing m9, m10 (m4 is not
    # docked yet, so m5 may not go); not before m5 waits at its pose
    assert ("m8", "dock", "m7") not in assigns(b.step(1, 0.05, states(1, {"m5": "staging"})))
    assert not b.stands_parked("m7") and not b.stands_parked("m4")  # m5 on its way; m4 free
    out = b.step(2, 0.1, states(2, {}))
    assert assigns(out)[:3] == [("m8", "dock", "m7"), ("m9", "follow", "m8"),
                                ("m10", "follow", "m9")]
    assert not any(m == "m5" for m, _, _ in assigns(out))
    # m2, m3, m4 dock in their slots meanwhile; with m8 still on its way in, m5 stays
    lead_q = q["m1"]
    for k, (m, lead) in enumerate((("m2", "m1"), ("m3", "m2"), ("m4", "m3")), 3):
        b.assigned.add(m)  # (sent to dock: the parallel rules are tested above)
        lead_q = np.array([*docking_target(lead_q, c.robot, c.robot), 0.0])
        now[m], docked[m] = lead_q, lead
        out = b.step(k, k * 0.05, states(k, {"m8": "docking"}))
        assert (m, lead) in b.links
    assert b.stationary("m4") and not any(m == "m5" for m, _, _ in assigns(out))
    # m8 latches behind m7: now m5 docks to m4 towing every module behind it
    now["m8"], docked["m8"] = np.array([*docking_target(now["m7"], c.robot, c.robot), 0.0]), "m7"
    out = b.step(6, 0.3, states(6, {}))
    assert ("m8", "m7") in b.links and not b.stands_parked("m1")
    assert assigns(out) == [("m5", "dock", "m4")] + [
        (m, "follow", f"m{int(m[1:]) - 1}") for m in ("m6", "m7", "m8", "m9", "m10")]


def test_a_module_lost_while_parts_are_built_splits_their_trains_and_plans_the_rest_behind():
    """m5 leads the second of three parts, m6 and m7 docked behind it, m9 and m10 behind m8;
    m2 stands docked to the head. m5 is lost: the trains of the parts (not the chain m1 ← m2)
    undock, and once they stand free the rest is planned again behind m2, without m5."""
    ids = [f"m{i}" for i in range(1, 11)]
    c = config([{"id": m, "x": -1.2 * i, "y": 0.0} for i, m in enumerate(ids)],
               assembly={"strategy": "parallel", "parts": 3})
    b = ChainBuilder(c, ids)
    b.start_linked([("m2", "m1"), ("m6", "m5"), ("m7", "m6"), ("m9", "m8"), ("m10", "m9")])
    q = q0s(c)
    b.step(0, 0.0, {m: state(m, q[m]) for m in q})
    out = b.lose("m5", 1.0, "left")
    assert sorted(assigns(out)) == sorted([("m6", "undock", "m5"), ("m7", "undock", "m6"),
                                           ("m9", "undock", "m8"), ("m10", "undock", "m9")])
    assert b.links == [("m2", "m1"), ("m6", "m5"), ("m7", "m6"), ("m9", "m8"), ("m10", "m9")]
    # m6 still latched: nothing planned yet
    docked = {"m2": "m1", "m6": "m5"}
    assert b.step(1, 0.05, {m: state(m, q[m], "docked" if m in docked else "idle",
                                     docked.get(m), step=1)
                            for m in ids if m != "m5"}) == []
    out = b.step(2, 0.1, {m: state(m, q[m], "docked" if m == "m2" else "idle",
                                    "m1" if m == "m2" else None, step=2)
                          for m in ids if m != "m5"})
    replan = [a for a in out if a.kind == "event" and a.event == "replan"]
    assert replan and b.order[:2] == ["m1", "m2"] and "m5" not in b.order
    assert sorted(b.order) == sorted(m for m in ids if m != "m5")
    assert b.links == [("m2", "m1")]


def _enters(path: np.ndarray, head: np.ndarray, x_lo: float, x_hi: float, half: float) -> bool:
    """Whether the polyline ``path`` (K, 2) (world), sampled every centimetre, comes within
    ``half`` of the line behind ``head`` between x_lo and x_hi in the head's frame."""
    pts = []
    for a, b in itertools.pairwise(path):
        n = max(2, int(np.hypot(*(b - a)) / 0.01))
        pts.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
    loc = state_in_frame(np.column_stack([np.vstack(pts), np.zeros((sum(map(len, pts)), 2))]),
                         head[:3])
    return bool(np.any((loc[:, 0] >= x_lo) & (loc[:, 0] <= x_hi) & (np.abs(loc[:, 1]) < half)))


def test_a_leg_that_clips_only_a_corner_of_the_corridor_crosses_it():
    """Exact: a 9 m leg inside the corridor for 4 cm (past its corner at x = −0.2, y = 0.5)
    crosses — 25 points sampled on it all missed that — moved 5 cm out, or ending short of
    the corner, it does not."""
    a, b = np.array([3.5, -2.3]), np.array([-3.7, 3.1])
    assert _crosses(a, b, -2.0, -ROUTE_CLEAR)
    out = np.array([0.0, 0.05])
    assert not _crosses(a + out, b + out, -2.0, -ROUTE_CLEAR)
    assert not _crosses(a, np.array([-0.15, 0.4375]), -2.0, -ROUTE_CLEAR)
    assert _crosses(np.array([-3.0, 0.0]), np.array([1.0, 0.0]), -2.0, -ROUTE_CLEAR)  # through


@pytest.mark.parametrize("j", [1, 3, 6])
def test_a_follower_whose_way_runs_along_the_chain_is_routed_round_it(j):
    head = np.array([-2.0, -0.5, math.radians(170.0), 0.0])
    p = RobotParams()
    slots = slot_poses(head, 6, p, p)
    slot = slots[j - 1]
    pose = staging_poses(slots, 1.1, 0.3, math.radians(25.0))[j - 1]
    x_slot = state_in_frame(np.array([*slot[:2], 0.0, 0.0]), head[:3])[0]
    routed = straight = 0
    for x, y in itertools.product(np.linspace(-6.0, 6.0, 13), np.linspace(-4.0, 4.0, 9)):
        start = np.array([x, y])
        if np.min(np.hypot(*(slots[:, :2] - start).T)) < 0.4 or np.hypot(*(head[:2] - start)) < 0.4:
            continue  # (not a start: a body stands there)
        via = route_round(start, pose, head, slot)
        path = np.array([start, *[v[:2] for v in via], pose[:2]])
        if j == 1:
            assert via == []  # only the head ahead of it: its detour passes that
            continue
        # no leg runs through the corridor ahead of its slot (the test's own, narrower one)
        assert not _enters(path, head, x_slot + 0.3, -ROUTE_CLEAR - 0.05, ROUTE_WIDTH - 0.05)
        straight += not via
        routed += bool(via)
        if via:
            assert _enters(np.array([start, pose[:2]]), head, x_slot + 0.25, -ROUTE_CLEAR,
                           ROUTE_WIDTH)  # routed only where the straight way would cross
            for v in via:  # beside the line, facing the head, as the staging pose does
                loc = state_in_frame(np.array([*v, 0.0]), head[:3])
                assert abs(loc[1]) == pytest.approx(ROUTE_SIDE)
                assert v[2] == pytest.approx(head[2])
            last = state_in_frame(np.array([*via[-1], 0.0]), head[:3])
            at = state_in_frame(np.array([*pose, 0.0]), head[:3])
            assert last[0] == pytest.approx(at[0] - ROUTE_PAST)
    if j > 1:
        assert routed > 10 and straight > 10  # the sweep has both kinds


def _assigned(m: str, task: str, leader: str | None = None) -> Assignment:
    """The coordinator's assignment of ``task`` to ``m`` at step 3."""
    return Assignment(swarm="s", module="coordinator", step=3, sim_time=0.15, to=m, task=task,
                      leader=leader, drive=0 if task == "drive" else None)


def _state_docked_to(m: str, docked_to: str | None) -> ModuleState:
    """``m``'s state of step 3, docked to ``docked_to`` (None: docking)."""
    return ModuleState(swarm="s", module=m, step=3, sim_time=0.15, q=[0.0] * 4,
                       phase="docked" if docked_to else "docking", docked_to=docked_to)


def test_the_links_of_a_moving_chain_are_its_riders_and_whom_they_ride_behind():
    """Whom the step waits for when lost: every module of a driving chain (head and
    followers), a towed follower and the part's head it rides behind — not a module docking on
    its own, a towed module not docked, nor a docked one standing."""
    from coordinator.process import moving_links

    a, st = _assigned, _state_docked_to

    sent = {"m1": a("m1", "drive"), "m2": a("m2", "drive", "m1"),  # a chain drives
            "m5": a("m5", "dock", "m4"), "m6": a("m6", "follow", "m5"),  # a part docks, towing
            "m7": a("m7", "follow", "m6"), "m8": a("m8", "dock", "m3"),  # m7 not docked yet
            "m9": a("m9", "hold"), "m10": a("m10", "idle", None)}  # standing, m10 docked
    last = {"m1": st("m1", None), "m2": st("m2", "m1"), "m5": st("m5", None),
            "m6": st("m6", "m5"), "m7": st("m7", None), "m8": st("m8", None),
            "m9": st("m9", None), "m10": st("m10", "m9")}
    assert moving_links(sent, last) == {"m1", "m2", "m5", "m6"}
    assert moving_links({}, last) == set() and moving_links(sent, {}) == {"m1", "m2"}


def test_only_the_frontmost_silent_link_of_a_moving_chain_is_stalled():
    """A chain m1 ← m2 ← m3 ← m4 drives: m2 hangs, so m3 and m4 wait for its motion — they are
    waiting behind it and are not stalled with it; m1 and m2 are not (nothing silent ahead of
    them). A module docked but not riding (m6 behind a standing m5) waits for no motion."""
    from coordinator.process import waiting_behind

    a, st = _assigned, _state_docked_to

    chain = ["m1", "m2", "m3", "m4"]
    sent = {m: a(m, "drive", None if i == 0 else chain[i - 1]) for i, m in enumerate(chain)}
    sent |= {"m5": a("m5", "hold"), "m6": a("m6", "idle")}
    last = {m: st(m, None if i == 0 else chain[i - 1]) for i, m in enumerate(chain)}
    last |= {"m5": st("m5", None), "m6": st("m6", "m5")}
    assert waiting_behind({"m2", "m3", "m4"}, sent, last) == {"m3", "m4"}
    assert waiting_behind({"m1", "m2", "m3", "m4"}, sent, last) == {"m2", "m3", "m4"}
    assert waiting_behind({"m4"}, sent, last) == set()  # the tail alone: stalled
    assert waiting_behind({"m2", "m4"}, sent, last) == {"m4"}  # m3 stepped: m4 waits on m2
    assert waiting_behind({"m5", "m6"}, sent, last) == set()
    assert waiting_behind({"m3"}, sent, {}) == set()  # no state of it: nothing known ahead
