"""The assembled chain drives as one robot: config validation, each module's share of it, the
coordinator's watch, and the distributed run of configs/drive.yaml."""

from __future__ import annotations

import math
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from test_swarm import (  # noqa: F401
    finish,
    free_port,
    rrd_contents,
    shipped_config,
    swarm_run,
)

from artpark_core import chain_model as cm
from artpark_core.kinematics import front_coupler, heading_rate, rear_coupler
from artpark_core.robot import Limits, RobotParams
from artpark_protocol.config import SwarmConfig, load_config
from artpark_protocol.errors import UserError
from artpark_protocol.messages import Assignment, ModuleState
from coordinator.scenario import DriveWatch
from modules.robot import RobotSide
from modules.sensors import Readings

ROOT = Path(__file__).resolve().parents[1]
S_CURVE = [[0.0, 0.0], [0.5, 2.0], [1.5, -2.0], [2.5, 0.0]]


def chain_config(drive: dict[str, Any], **over: Any) -> dict[str, Any]:
    cfg: dict[str, Any] = {
        "swarm": f"t{uuid.uuid4().hex[:10]}",
        "zenoh": {"listen": [f"tcp/127.0.0.1:{free_port()}"]},
        "sim": {"dt": 0.01, "control_period": 0.05, "duration": 60.0, "seed": 1,
                "step_timeout": 5.0},
        "robot": {"limits": {"v_max": 0.3, "omega_max": 1.0, "phi_max_deg": 45.0}},
        "start": {"chain": ["m1", "m2", "m3", "m4"]},
        "scenario": [{"drive": drive}],
    }
    cfg.update(over)
    return cfg


def error(tmp_path: Path, cfg: dict[str, Any]) -> str:
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(UserError) as e:
        load_config(path)
    assert "\n" not in str(e.value)
    return str(e.value)


@pytest.mark.parametrize("drive, over, needle", [
    ({"length": 2, "circle": {"radius": 0.2}}, {},
     "scenario.0.drive: curvature 5 1/m is beyond the 4.14 1/m this chain can follow without "
     "slip at its 45 deg joint limit"),
    ({"length": 2, "curvature": S_CURVE}, {"robot": {"coupling": "rigid"}},
     "scenario.0.drive: curvature 2 1/m: a chain of rigid docks cannot turn; it would need "
     "0.01 m/s of lateral slip"),
    ({"length": 2, "speed": -0.1, "circle": {"radius": 1}}, {}, "drive.speed: Input should be "
                                                                 "greater than 0"),
    ({"length": 2}, {}, "give one of circle, curvature or path"),
    ({"path": [[0, 0], [1, 0], [1, 1]]}, {"robot": {"coupling": "rigid"}},
     "scenario.0.drive.path: a chain of rigid docks cannot turn"),
    ({"circle": {"radius": 1}}, {}, "drive.length: needed with circle or curvature"),
    ({"length": 2, "curvature": [[1, 0], [0, 1]]}, {}, "the arc lengths s must not decrease"),
    ({"length": 2, "circle": {"radius": 1}}, {"scenario": [{"split": {"at": ["m4"]}}, {
        "drive": {"length": 2, "circle": {"radius": 1}}}]},
     "scenario.1.drive: the chain must be assembled first (2 of 3 links stand"),
    ({"length": 2, "circle": {"radius": 1}}, {"robot": {"coupling": "hinge"}},
     "robot.coupling: must be one of pin, rigid"),
])
def test_a_drive_the_chain_cannot_follow_is_a_one_line_error(tmp_path, drive, over, needle):
    assert needle in error(tmp_path, chain_config(drive, **over))


def test_validate_prints_the_sharpest_curvature_the_chain_can_follow(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(chain_config({"length": 2, "curvature": S_CURVE})))
    p = subprocess.run([sys.executable, "-m", "artpark_swarm.cli", "validate", str(path)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert ("scenario.0.drive: sharpest curvature 2 1/m; the 4-module chain can follow "
            "4.14 1/m at its 45 deg joint limit") in p.stdout


def test_a_rigid_or_reversing_chain_is_refused_before_it_moves():
    pin = [RobotParams()] * 3
    cm.check_drive(0.1, [2.0, -2.0], pin)  # feasible: no error
    with pytest.raises(cm.Infeasible, match="drives forward only"):
        cm.check_drive(-0.1, [0.0], pin)
    rigid = [RobotParams(coupling="rigid")] * 3
    cm.check_drive(0.1, [0.0], rigid)  # straight: a rigid chain translates
    with pytest.raises(cm.Infeasible, match=r"0\.005 m/s of lateral slip"):
        cm.check_drive(0.1, [1.0], rigid)
    assert cm.rigid_slip(0.1, 1.0, rigid) == pytest.approx(0.5 * 0.1 * 0.1)


# ---------------------------------------------------------------------------------------------
# each module's share


def drive_assignment(c: SwarmConfig, to: str, leader: str | None) -> Assignment:
    return Assignment(swarm=c.swarm, module="coordinator", step=0, sim_time=0.0, to=to,
                      task="drive", leader=leader, drive=0)


def test_the_head_follows_the_path_by_odometry_and_stops_at_its_length():
    c = SwarmConfig.model_validate(chain_config({"length": 0.3, "speed": 0.1,
                                                 "curvature": S_CURVE}))
    head = RobotSide(c, "m1")
    head.assign(drive_assignment(c, "m1", None))
    assert head.phase == "driving"
    p, spec = c.robot_for("m1"), c.phases()[0].spec
    phi, steps = 0.0, 0
    while head.phase == "driving":
        u, _ = head.step(Readings(phi=phi))
        s = 0.1 * 0.05 * steps
        if head.phase == "driving":
            assert u == pytest.approx(cm.head_command(0.1, spec.curvature_at(s), phi, p))
            assert heading_rate(phi, u[0], u[1], p.l1, p.l2) == pytest.approx(
                0.1 * spec.curvature_at(s))
            assert head.rear == pytest.approx(cm.rear_motion(u[0], 0.1 * spec.curvature_at(s),
                                                             u[1], phi, p))
        phi += 0.05 * u[1]
        steps += 1
    assert steps == 61 and head.driven == pytest.approx(0.3)  # 60 steps of 5 mm, then it holds


def test_a_follower_moves_as_its_leaders_rear_axle_carries_the_pin():
    c = SwarmConfig.model_validate(chain_config({"length": 1, "circle": {"radius": 0.5}}))
    f = RobotSide(c, "m2")
    f.resume(None, "m1", ["m1", "m2", "m3", "m4"])  # docked, as the run starts
    f.assign(drive_assignment(c, "m2", "m1"))
    p = c.robot_for("m2")
    u, _ = f.step(Readings(phi=0.1, coupler_angle=0.2, leader_rear=(0.1, 0.3)))
    v, psidot = cm.follower_motion(0.1, 0.3, 0.2, p.rear_coupler, p.front_coupler)
    assert u == pytest.approx([v, cm.joint_rate_for(psidot, v, 0.1, p)])
    assert f.phase == "driving" and f.docked_to == "m1"
    u, _ = f.step(Readings(phi=0.1))  # no word from its leader: it stands, still docked
    assert not u.any() and f.phase == "docked" and f.rear == (0.0, 0.0)


# ---------------------------------------------------------------------------------------------
# the coordinator's watch


def states_of(q: np.ndarray, step: int) -> dict[str, ModuleState]:
    return {f"m{i + 1}": ModuleState(swarm="s", module=f"m{i + 1}", step=step,
                                     sim_time=step * 0.05, q=list(map(float, q[i])),
                                     phase="docked", docked_to=f"m{i}" if i else None)
            for i in range(len(q))}


def test_the_watch_measures_gaps_slip_joints_and_off_tracking():
    p = RobotParams(limits=Limits(phi_max_deg=45.0))
    chain = [p] * 3
    t, zs = cm.drive(np.zeros(cm.state_size(3)), 0.1, lambda s: 0.0, 5.0, 0.05, chain)
    w = DriveWatch(["m1", "m2", "m3"], chain, 0.05)
    for k, z in enumerate(zs):
        w.update(states_of(cm.poses(z, chain), k))
    rec = w.record()
    assert rec.max_gap < 1e-12 and rec.off_tracking < 1e-9 and rec.max_lateral_velocity < 1e-9
    assert rec.joint_margin_deg == pytest.approx(45.0)
    # the last module 2 mm off its pin and sliding 1 mm sideways a step
    w = DriveWatch(["m1", "m2", "m3"], chain, 0.05)
    for k, z in enumerate(zs[:20]):
        q = cm.poses(z, chain)
        q[2, :2] += [-0.002, 0.001 * k]
        w.update(states_of(q, k))
    rec = w.record()
    assert rec.max_gap == pytest.approx(math.hypot(0.002, 0.019), abs=1e-9)
    assert rec.max_lateral_velocity == pytest.approx(0.02, rel=1e-6)
    assert rec.off_tracking == pytest.approx(0.019, abs=1e-9)  # its rear axle left the line
    # ... or standing bent 10 degrees
    w = DriveWatch(["m1", "m2", "m3"], chain, 0.05)
    q = cm.poses(zs[0], chain)
    q[1, 3] = math.radians(-10)
    w.update(states_of(q, 0))
    assert w.record().joint_margin_deg == pytest.approx(35.0)


# ---------------------------------------------------------------------------------------------
# distributed


def test_the_shipped_drive_assembles_then_drives_with_the_couplers_together(
        tmp_path, swarm_run):  # noqa: F811
    import pyarrow.parquet as pq

    path, _ = shipped_config(tmp_path, "drive.yaml")
    code, summary, err = finish(swarm_run(path, tmp_path / "run"))
    assert code == 0, err
    assert summary["ok"] and summary["assembled"] and summary["clean"]
    assert [(p["kind"], p["ok"]) for p in summary["phases"]] == [("assemble", True),
                                                                 ("drive", True)]
    drive = summary["phases"][1]
    rec = drive["drive"]
    assert rec["max_gap"] < 1e-3 and 0 < rec["off_tracking"] < 0.1
    assert rec["max_gap"] - rec["start_gap"] < 2e-4  # the drive itself opens them < 0.2 mm
    assert rec["joint_margin_deg"] > 0
    # on the truth, every step of the drive: every pair of couplers within 1 mm
    t = pq.read_table(tmp_path / "run" / "trajectories.parquet").to_pydict()
    c = load_config(path)
    order = summary["chain"]
    by_step: dict[int, dict[str, np.ndarray]] = {}
    for i, k in enumerate(t["step"]):
        by_step.setdefault(k, {})[t["module"][i]] = np.array(
            [t["x"][i], t["y"][i], t["psi"][i], t["phi"][i]])
    steps = [k for k, s in zip(t["step"], t["sim_time"], strict=True)
             if drive["start"] <= s <= drive["end"]]
    worst = 0.0
    for k in sorted(set(steps)):
        q = by_step[k]
        for lead, f in zip(order, order[1:], strict=False):
            gap = front_coupler(q[f], c.robot_for(f)) - rear_coupler(q[lead], c.robot_for(lead))
            worst = max(worst, float(np.hypot(*gap)))
    assert worst < 1e-3
    head = by_step[max(steps)][order[0]]
    start = by_step[min(steps)][order[0]]
    assert math.dist(head[:2], start[:2]) > 2.0  # it went somewhere
    entities, _ = rrd_contents(Path(summary["recording"]))
    assert f"/plots/{order[1]}/coupler_angle" in entities


# ---------------------------------------------------------------------------------------------
# waypoints: pure pursuit


def test_pure_pursuit_steers_onto_the_path():
    from artpark_core.planning.pursuit import pursue

    line = np.array([[0.0, 0.0], [5.0, 0.0]])
    on = pursue(np.array([1.0, 0.0, 0.0]), line, 0.3)
    assert on.curvature == pytest.approx(0.0) and on.s == pytest.approx(1.0)
    assert on.left == pytest.approx(4.0)
    right_of = pursue(np.array([1.0, -0.1, 0.0]), line, 0.3)  # below the line: turn left
    assert right_of.curvature > 0 and pursue(np.array([1.0, 0.1, 0.0]), line, 0.3).curvature < 0
    r = 1.0  # on a circle of radius 1, tangent: κ ≈ 1/r
    arc = np.array([[math.sin(a), 1 - math.cos(a)] for a in np.linspace(0, 3, 300)])
    assert pursue(np.array([0.0, 0.0, 0.0]), arc, 0.2).curvature == pytest.approx(1 / r,
                                                                                  rel=0.01)


def test_the_head_pursues_waypoints_to_the_last_one_within_what_the_chain_follows():
    from artpark_core.plant import Plant

    waypoints = [[0, 0], [1, 0], [2, 1], [2, 2.5]]
    c = SwarmConfig.model_validate(chain_config({"speed": 0.1, "path": waypoints}))
    head = RobotSide(c, "m1")
    head.assign(drive_assignment(c, "m1", None))
    p = c.robot_for("m1")
    plant = Plant(p, np.asarray(c.module("m1").q0()))
    kappas = []
    for _ in range(2000):
        q = plant.q
        u, _ = head.step(Readings(phi=float(q[3]), position=q[:3].copy()))
        if head.phase == "holding":
            break
        kappas.append(heading_rate(float(q[3]), u[0], u[1], p.l1, p.l2) / u[0])
        plant.step(u, 0.01, 5)
    assert head.phase == "holding"
    assert math.dist(plant.q[:2], waypoints[-1]) < 0.05
    kmax = cm.max_curvature(math.radians(45), [p] * 4)
    assert max(abs(k) for k in kappas) <= kmax + 1e-9
    assert max(abs(b - a) for a, b in zip(kappas, kappas[1:], strict=False)) <= (
        4.0 * 0.1 * 0.05 + 1e-9)  # eased: curvature_rate x speed x period


def test_a_follower_restarted_mid_drive_drives_on_behind_its_leader():
    """A follower's process lost mid-drive and restarted takes up its last state — docked, its
    assignment the drive — and moves on its leader's motion at once, as the one before it did
    (it had no drive to take up and failed its first step)."""
    c = SwarmConfig.model_validate(chain_config({"length": 1, "circle": {"radius": 0.5}}))
    f = RobotSide(c, "m2")
    f.resume(drive_assignment(c, "m2", "m1"), "m1", ["m1", "m2", "m3", "m4"])
    p = c.robot_for("m2")
    u, _ = f.step(Readings(phi=0.1, coupler_angle=0.2, leader_rear=(0.1, 0.3)))
    v, psidot = cm.follower_motion(0.1, 0.3, 0.2, p.rear_coupler, p.front_coupler)
    assert u == pytest.approx([v, cm.joint_rate_for(psidot, v, 0.1, p)])
    assert f.phase == "driving" and f.docked_to == "m1" and f.drive_steps == 1
    assert f.rear == pytest.approx(cm.rear_motion(u[0], psidot, u[1], 0.1, p))


def run_pair(c: SwarmConfig, steps: int) -> tuple[dict[str, list[np.ndarray]], dict[int, Any]]:
    """m1 heads the drive and m2 follows on its motions, world and robot sides in one process
    (no bus), from the step after the assignment's on: each one's q before every step, by
    module, and m1's motion of every step."""
    from artpark_protocol.messages import Motion
    from modules.world import WorldSide

    order = c.start.chain
    worlds = {m: WorldSide(c, m) for m in ("m1", "m2")}
    head, f = RobotSide(c, "m1"), RobotSide(c, "m2")
    head.assign(drive_assignment(c, "m1", None))
    f.resume(None, "m1", order)
    f.assign(drive_assignment(c, "m2", "m1"))
    qs: dict[str, list[np.ndarray]] = {"m1": [], "m2": []}
    motions = {}
    for k in range(1, steps + 1):
        q1, q2 = worlds["m1"].q.copy(), worlds["m2"].q.copy()
        u1, _ = head.step(Readings(phi=q1[3], position=worlds["m1"].surroundings({})[0]))
        motions[k] = Motion(swarm=c.swarm, module="m1", step=k, sim_time=k * 0.05,
                            q=list(map(float, q1)), rear=list(head.rear))
        u2, _ = f.step(Readings(phi=q2[3], coupler_angle=worlds["m2"].coupler_angle(q1),
                                leader_rear=head.rear))
        worlds["m1"].integrate(u1)
        worlds["m2"].integrate(u2)
        qs["m1"].append(q1)
        qs["m2"].append(q2)
    for m in qs:
        qs[m].append(worlds[m].q.copy())  # (after the last step)
    return qs, motions


@pytest.mark.parametrize("who", ["m1", "m2"])
def test_a_link_restarted_mid_drive_takes_its_missed_steps_again_to_the_bit(who: str):
    """catch_up: a module restarted from its state of step j takes steps j… again as the lost
    process made them — the follower on its leader's motions, the head on its path driven
    ahead to step j (:meth:`RobotSide.resume`) — and its truth is the lost one's, bit for
    bit; a missing motion of the leader leaves the follower standing that step."""
    from modules.process import catch_up
    from modules.world import WorldSide

    c = SwarmConfig.model_validate(chain_config({"length": 2, "speed": 0.1,
                                                 "curvature": S_CURVE}))
    qs, motions = run_pair(c, 160)
    j, last = 120, 124  # (on the curve: the head's command changes every step)
    # (step k is qs[.][k - 1])
    world, robot = WorldSide(c, who), RobotSide(c, who)
    world.resume(qs[who][j - 1])
    leader = None if who == "m1" else "m1"
    robot.resume(drive_assignment(c, who, leader), leader, c.start.chain, j)
    lead = None if who == "m1" else motions
    taken = list(catch_up(world, robot, lead, j, last))
    assert [k for k, _, _ in taken] == list(range(j, last + 1))
    for k, q, rear in taken:
        assert q == list(map(float, qs[who][k - 1])) and rear is not None
    assert np.array_equal(world.q, qs[who][last])  # the truth after step `last`, to the bit
    if who == "m2":
        world.resume(qs[who][j - 1])
        robot.resume(drive_assignment(c, who, leader), leader, c.start.chain, j)
        gap = {k: m for k, m in motions.items() if k != j}
        (_, q, _), = list(catch_up(world, robot, gap, j, j))
        assert np.array_equal(world.q, q)  # no motion of its leader: it stood


def test_a_towed_follower_rides_on_its_leaders_motion_and_stands_without_it():
    """Task follow (assembly in parts): docked behind its leader, it moves as in a drive while
    its leader's motion comes, says so (phase driving), tells its own rear axle's motion to the
    module behind it, and stands docked once none comes."""
    c = SwarmConfig.model_validate(chain_config({"length": 1, "circle": {"radius": 0.5}}))
    f = RobotSide(c, "m2")
    f.resume(None, "m1", ["m1", "m2", "m3", "m4"])
    f.assign(Assignment(swarm=c.swarm, module="coordinator", step=0, sim_time=0.0, to="m2",
                        task="follow", leader="m1"))
    p = c.robot_for("m2")
    u, _ = f.step(Readings(phi=0.1, coupler_angle=0.2, leader_rear=(0.1, 0.3)))
    v, psidot = cm.follower_motion(0.1, 0.3, 0.2, p.rear_coupler, p.front_coupler)
    assert u == pytest.approx([v, cm.joint_rate_for(psidot, v, 0.1, p)])
    assert f.phase == "driving" and f.docked_to == "m1"
    assert f.rear == pytest.approx(cm.rear_motion(u[0], psidot, u[1], 0.1, p))
    u, _ = f.step(Readings(phi=0.1))
    assert not u.any() and f.phase == "docked" and f.docked_to == "m1"


def test_the_train_behind_a_module_is_every_module_latched_behind_it_all_the_way_down():
    from modules.leader_state import train_behind

    def st(m: str, docked_to: str | None) -> ModuleState:
        return ModuleState(swarm="s", module=m, step=0, sim_time=0.0, q=[0.0] * 4,
                           phase="docked" if docked_to else "waiting", docked_to=docked_to)

    states = {"m5": st("m5", None), "m6": st("m6", "m5"), "m7": st("m7", "m6"),
              "m8": st("m8", None), "m9": st("m9", "m8")}
    assert train_behind("m5", states) == {"m6", "m7"}
    assert train_behind("m6", states) == {"m7"}
    assert train_behind("m7", states) == set() and train_behind("m8", states) == {"m9"}
