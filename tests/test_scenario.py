"""Scenarios: a run that starts assembled, splits, disperses, holds and reassembles.

Unit tests of the pure parts (the phases' plans, the config's validation) and integration
tests of the cycle: real processes, real zenoh on loopback, the real recording read back.
"""

from __future__ import annotations

import math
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
    rrd_verify,
    shipped_config,
    swarm_run,
)

from artpark_core.contact import contacts
from artpark_core.kinematics import front_coupler, rear_coupler
from artpark_core.robot import RobotParams
from artpark_protocol.config import (
    AssemblePhase,
    DispersePhase,
    SwarmConfig,
    load_config,
)
from artpark_protocol.errors import UserError
from artpark_protocol.messages import ModuleState
from coordinator.scenario import (
    PhaseFailed,
    Scenario,
    chains_of,
    disperse_goals,
    overlapping_goal,
    plan_phase,
    split_plan,
)
from modules.robot import backout_steps

ROOT = Path(__file__).resolve().parents[1]
P = RobotParams()


def base(**over: Any) -> dict[str, Any]:
    cfg: dict[str, Any] = {
        "swarm": f"t{uuid.uuid4().hex[:10]}",
        "zenoh": {"listen": [f"tcp/127.0.0.1:{free_port()}"]},
        "sim": {"dt": 0.01, "control_period": 0.05, "duration": 120.0, "seed": 3,
                "step_timeout": 5.0, "join_timeout": 60.0},
        "robot": {"limits": {"v_max": 0.3, "omega_max": 1.0, "phi_max_deg": 60.0}},
        "perception": {"feedback": "beacons", "sigma_deg": 0.1, "max_range": 8.0},
        "start": {"chain": ["m1", "m2", "m3", "m4"], "head_pose": {"x": 1.0, "y": 0.5,
                                                                  "psi_deg": 30.0}},
    }
    cfg.update(over)
    return cfg


# ---------------------------------------------------------------------------------------------
# a chain to start from


def test_a_starting_chain_is_laid_docked_with_couplers_meeting():
    c = SwarmConfig.model_validate(base())
    assert c.module_ids == ["m1", "m2", "m3", "m4"]
    assert c.start_links() == [("m2", "m1"), ("m3", "m2"), ("m4", "m3")]
    q = {m.id: np.asarray(m.q0()) for m in c.modules}
    for f, lead in c.start_links():
        gap = front_coupler(q[f], P) - rear_coupler(q[lead], P)
        assert np.hypot(*gap) < 1e-12
        assert math.remainder(q[f][2] - q[lead][2], math.tau) == pytest.approx(0.0, abs=1e-12)
    states = np.array(list(q.values()))
    allowed = [(1, 0), (2, 1), (3, 2)]
    assert contacts(states, [P] * 4, []) == []  # the bodies meet, none overlaps
    gap = 2 * (P.front_coupler - P.overhang)  # the couplers stand out of the bodies
    closer = states.copy()  # a follower 1 mm farther in than that overlaps its leader
    closer[1, :2] += (gap + 0.001) * np.array([math.cos(states[1, 2]), math.sin(states[1, 2])])
    hits = contacts(closer, [P] * 4, [])
    assert [(h.a, h.b) for h in hits] == [(0, 1)] and contacts(closer, [P] * 4, allowed) == []


def bad(tmp_path: Path, cfg: dict[str, Any]) -> str:
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(UserError) as e:
        load_config(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{path}: ")
    return msg


@pytest.mark.parametrize("over, needle", [
    ({"start": {"chain": ["m1", "m2", "m1"]}}, "start.chain.2: 'm1' listed twice"),
    ({"scenario": [{"dance": {}}]}, "scenario.0: unknown phase 'dance'"),
    ({"scenario": [{"split": {}, "hold": {"time": 1}}]}, "scenario.0: a phase is one of"),
    ({"scenario": [{"split": {"at": ["m9"]}}]}, "scenario.0.split.at.0: unknown module 'm9'"),
    ({"scenario": [{"split": {"at": ["m1"]}}]}, "scenario.0.split.at.0: 'm1' is not docked"),
    ({"scenario": [{"hold": {"time": -1}}]}, "scenario.0: hold.time: Input should be greater"),
    ({"scenario": [{"split": {"wide": 1}}]}, "scenario.0: split.wide: unknown key"),
    ({"scenario": [{"split": {}}, {"reassemble": {"order": ["m1", "m2", "m3", "m5"]}}]},
     "scenario.1.reassemble.order.3: unknown module 'm5'"),
    ({"scenario": [{"disperse": {"region": {"area": [6, 6]}}}]},
     "scenario.0.disperse: every module is in a chain at this point"),
    ({"scenario": [{"split": {}}, {"disperse": {"region": {"area": [1, 1],
                                                           "min_separation": 1.5}}}]},
     "scenario.1.disperse.region.area: 4 modules cannot be placed 1.5 m apart in 1 x 1 m"),
    ({"scenario": [{"split": {"at": ["m3"]}}, {"disperse": {"modules": ["m2"],
                                                            "region": {"area": [6, 6]}}}]},
     "scenario.1.disperse: m2 is in a chain at this point"),
    ({"scenario": [{"split": {"at": ["m3"]}},
                   {"reassemble": {"order": ["m1", "m3", "m2", "m4"]}}]},
     "scenario.1.reassemble.order: m2 is docked to m1 at this point"),
    ({"modules": [{"id": "m1", "x": 0, "y": 0}]}, "start: give the modules either as modules"),
])
def test_scenario_mistakes_are_one_line_errors(tmp_path, over, needle):
    assert needle in bad(tmp_path, base(**over))


@pytest.mark.parametrize("over, needle", [
    ({"scenario": [{"dance": {}}]}, "unknown phase 'dance'"),
    ({"scenario": [{"split": {}}, {"reassemble": {"head": "m7"}}]}, "unknown module 'm7'"),
    ({"start": {"chain": ["m1", "m2", "m2"]}}, "'m2' listed twice"),
    ({"scenario": [{"split": {}}, {"disperse": {"region": {"area": [1, 1]}}}]},
     "cannot be placed 1.2 m apart in 1 x 1 m"),
], ids=["unknown phase", "unknown module", "module twice", "region too small"])
def test_a_scenario_mistake_exits_2_at_the_cli(tmp_path, over, needle):
    import subprocess
    import sys

    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(base(**over)))
    p = subprocess.run([sys.executable, "-m", "artpark_swarm.cli", "up", str(path), "--out",
                        str(tmp_path / "run")], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and needle in p.stderr
    assert "Traceback" not in p.stderr and not (tmp_path / "run").exists()


def test_the_shipped_reconfigure_config_validates_and_reads_back():
    c = load_config(ROOT / "configs" / "reconfigure.yaml")
    assert [p.kind for p in c.phases()] == ["split", "disperse", "hold", "reassemble"]
    again = SwarmConfig.model_validate(c.model_dump(mode="json"))
    assert again.phases() == c.phases() and again.modules == c.modules
    plain = load_config(ROOT / "configs" / "3mod.yaml")
    assert [p.kind for p in plain.phases()] == ["assemble"]


# ---------------------------------------------------------------------------------------------
# the phases' plans


def test_chains_of_links():
    assert chains_of([("b", "a"), ("c", "b"), ("y", "x")]) == [["a", "b", "c"], ["x", "y"]]
    assert chains_of([]) == []


def test_split_takes_every_follower_behind_and_opens_the_gaps_together():
    links = [("m2", "m1"), ("m3", "m2"), ("m4", "m3"), ("m5", "m4")]
    assert split_plan("all", links, 0.3) == pytest.approx(
        {"m2": 0.3, "m3": 0.6, "m4": 0.9, "m5": 1.2})
    assert split_plan(["m3"], links, 0.3) == pytest.approx({"m3": 0.3, "m4": 0.6, "m5": 0.9})
    assert split_plan(["m5"], links, 0.25) == pytest.approx({"m5": 0.25})
    with pytest.raises(PhaseFailed, match="m1 is docked to nothing"):
        split_plan(["m1"], links, 0.3)


def test_backing_out_covers_the_distance_exactly():
    for d, v in ((0.3, 0.15), (1.2, 0.15), (0.05, 0.2), (0.9, 0.1125)):
        n = backout_steps(d, v, 0.05)
        assert n * 0.05 * (d / (n * 0.05)) == pytest.approx(d)
        assert d / (n * 0.05) <= v + 1e-12  # never faster than asked


def test_disperse_goals_are_drawn_apart_and_taken_by_least_travel():
    spec = DispersePhase.model_validate({"region": {"area": [6, 6], "centre": [10, -2],
                                                    "min_separation": 1.5}})
    where = {m: np.array([10.0 + dx, -2.0, 0.0, 0.0]) for m, dx in
             (("a", -2.5), ("b", 0.0), ("c", 2.5))}
    goals = disperse_goals(spec, ["a", "b", "c"], where, P, np.random.default_rng(1))
    pts = np.array([g[:2] for g in goals.values()])
    assert np.all(np.abs(pts - [10, -2]) <= 3.0)
    d = np.hypot(*(pts[:, None] - pts[None]).reshape(-1, 2).T).reshape(3, 3)
    assert d[~np.eye(3, dtype=bool)].min() >= 1.5
    total = sum(math.dist(where[m][:2], goals[m][:2]) for m in goals)
    import itertools

    for perm in itertools.permutations(goals.values()):  # no other assignment is shorter
        other = sum(math.dist(where[m][:2], g[:2]) for m, g in zip(goals, perm, strict=True))
        assert total <= other + 1e-9
    again = disperse_goals(spec, ["a", "b", "c"], where, P, np.random.default_rng(1))
    assert all(np.array_equal(goals[m], again[m]) for m in goals)  # seeded


def test_a_goal_inside_a_standing_module_or_another_goal_is_refused():
    robots = {m: P for m in "abc"}
    standing = {"c": np.array([0.0, 0.0, 0.0, 0.0])}
    assert overlapping_goal({"a": np.array([3.0, 0.0, 0.0]), "b": np.array([0.0, 3.0, 1.0])},
                            standing, robots) is None
    why = overlapping_goal({"a": np.array([0.05, 0.0, 0.0])}, standing, robots)
    assert why is not None and why.startswith("a's goal (0.05, 0.00) lies inside c")
    why = overlapping_goal({"a": np.array([3.0, 0.0, 0.0]), "b": np.array([3.1, 0.0, 0.0])},
                           standing, robots)
    assert why == "a's and b's goals overlap"


def test_reassembly_keeps_the_chain_standing_and_refuses_one_that_breaks_it():
    q = {"a": np.array([0.0, 0.0, 0.0, 0.0]), "b": np.array([-0.3, 0.0, 0.0, 0.0]),
         "c": np.array([-2.0, 1.0, 0.5, 0.0]), "d": np.array([-2.0, -1.0, -0.5, 0.0])}
    robots = {m: P for m in q}
    auto = AssemblePhase()
    order = plan_phase(auto, list(q), [("b", "a")], q, robots, P, (1.1, 0.3))
    assert order[:2] == ["a", "b"] and sorted(order[2:]) == ["c", "d"]
    with pytest.raises(PhaseFailed, match="b is docked to a"):
        plan_phase(AssemblePhase(order=["c", "a", "d", "b"]), list(q), [("b", "a")], q, robots,
                   P, (1.1, 0.3))
    with pytest.raises(PhaseFailed, match="its head a cannot become a follower of c"):
        plan_phase(AssemblePhase(head="c"), list(q), [("b", "a")], q, robots, P, (1.1, 0.3))
    with pytest.raises(PhaseFailed, match="2 chains stand"):
        plan_phase(auto, list(q), [("b", "a"), ("d", "c")], q, robots, P, (1.1, 0.3))


def state(c: SwarmConfig, m: str, k: int, phase: str, docked_to: str | None = None
          ) -> ModuleState:
    return ModuleState(swarm=c.swarm, module=m, step=k, sim_time=k * 0.05,
                       q=c.module(m).q0(), phase=phase, docked_to=docked_to)


def test_a_split_phase_ends_when_every_follower_stands_free():
    c = SwarmConfig.model_validate(base(scenario=[{"split": {"at": ["m3"]}},
                                                  {"hold": {"time": 0.1}}]))
    sc = Scenario(c)
    first = {m: state(c, m, 0, "docked" if m != "m1" else "idle", lead)
             for m, lead in (("m1", None), ("m2", "m1"), ("m3", "m2"), ("m4", "m3"))}
    acts = sc.step(0, 0.0, first)
    undock = {a.module: (a.distance, a.speed) for a in acts if a.kind == "assign"}
    assert undock == {"m3": pytest.approx((0.3, 0.075)), "m4": pytest.approx((0.6, 0.15))}
    assert sc.kind == "split" and not sc.done
    later = {"m3": state(c, "m3", 1, "idle"), "m4": state(c, "m4", 1, "undocking")}
    sc.step(1, 0.05, later)
    assert sc.kind == "split" and set(sc.builder.confirmed) == {"m2", "m4"}
    acts = sc.step(2, 0.1, {"m4": state(c, "m4", 2, "idle")})
    assert sc.kind == "hold" and set(sc.builder.confirmed) == {"m2"}
    ends = [a for a in acts if a.kind == "event" and a.event == "phase"]
    assert ends and ends[0].data["ok"] is True and ends[0].data["end"] == pytest.approx(0.1)
    for k in (3, 4):  # the hold begins at the next step, 0.15 s, and lasts 0.1 s
        sc.step(k, k * 0.05, {})
        assert not sc.done
    sc.step(5, 0.25, {})
    assert sc.done and sc.ok and not sc.assembled
    assert [(r.kind, r.ok) for r in sc.records()] == [("split", True), ("hold", True)]


# ---------------------------------------------------------------------------------------------
# the cycle, distributed


def couplers_meet(summary: dict[str, Any], tol: float) -> None:
    for m, r in summary["modules"].items():
        lead = r["docked_to"]
        if lead is not None:
            gap = np.subtract(r["front_coupler"], summary["modules"][lead]["rear_coupler"])
            assert np.hypot(*gap) <= tol, (m, lead, gap)


def test_the_shipped_reconfiguration_completes_every_phase_clean(tmp_path, swarm_run):  # noqa: F811
    import pyarrow.parquet as pq

    path, _ = shipped_config(tmp_path, "reconfigure.yaml")
    code, summary, err = finish(swarm_run(path, tmp_path / "run"))
    assert code == 0, err
    assert summary["ok"] and summary["assembled"] and summary["clean"]
    assert [(p["kind"], p["ok"]) for p in summary["phases"]] == [
        ("split", True), ("disperse", True), ("hold", True), ("reassemble", True)]
    assert summary["chain"] == ["m5", "m4", "m3", "m2", "m1"]  # reversed, around the old tail
    assert summary["phases"][3]["docks"] == 4 and len(summary["docks"]) == 4
    assert summary["collisions"] == []
    couplers_meet(summary, 0.006)
    rec = summary["phases"]
    for a, b in zip(rec, rec[1:], strict=False):
        assert a["end"] <= b["start"]
    # the modules went their ways: every one at least 1 m from its start in the dispersal
    table = pq.read_table(tmp_path / "run" / "trajectories.parquet").to_pydict()
    t = np.asarray(table["sim_time"])
    held = (t > rec[2]["start"]) & (t < rec[2]["end"])
    mods = np.asarray(table["module"])
    xy = np.column_stack([table["x"], table["y"]])
    pts = np.array([xy[held & (mods == m)].mean(axis=0) for m in sorted(set(mods))])
    d = np.hypot(*(pts[:, None] - pts[None]).reshape(-1, 2).T).reshape(len(pts), len(pts))
    assert d[~np.eye(len(pts), dtype=bool)].min() >= 1.0  # dispersed, then reassembled
    assert rrd_verify(Path(summary["recording"])).returncode == 0
    entities, _ = rrd_contents(Path(summary["recording"]))
    assert "/chain" in entities and "/events" in entities


def test_a_middle_link_splits_and_the_chain_reassembles(tmp_path, swarm_run):  # noqa: F811
    cfg = base(scenario=[{"split": {"at": ["m3"]}}, {"hold": {"time": 1.0}},
                         {"reassemble": {"order": ["m1", "m2", "m3", "m4"]}}])
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    code, summary, err = finish(swarm_run(path, tmp_path / "run"))
    assert code == 0, err
    assert summary["ok"] and summary["clean"] and summary["chain"] == ["m1", "m2", "m3", "m4"]
    assert [p["kind"] for p in summary["phases"]] == ["split", "hold", "reassemble"]
    assert {(d["follower"], d["leader"]) for d in summary["docks"]} == {("m3", "m2"),
                                                                        ("m4", "m3")}
    m2 = summary["modules"]["m2"]  # its link never opened: docked from the start
    assert m2["docked_to"] == "m1" and m2["dock_time"] == 0.0
    couplers_meet(summary, 0.006)


def test_a_disperse_goal_inside_a_module_fails_with_its_reason(tmp_path, swarm_run):  # noqa: F811
    cfg = base(start={"chain": ["m1", "m2", "m3"]},
               scenario=[{"split": {"at": ["m3"]}},
                         {"disperse": {"poses": [{"id": "m3", "x": 0.0, "y": 0.0}]}},
                         {"reassemble": {}}])
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    code, summary, err = finish(swarm_run(path, tmp_path / "run"))
    assert code == 1
    assert not summary["ok"] and not summary["assembled"]
    assert [(p["kind"], p["ok"]) for p in summary["phases"]] == [("split", True),
                                                                 ("disperse", False)]
    assert summary["phases"][1]["reason"] == (
        "m3's goal (0.00, 0.00) lies inside m1, which stands there")


def test_a_run_taken_over_goes_on_with_its_assembly_phase_and_keeps_the_phases_over():
    from artpark_protocol.messages import PhaseRecord

    c = load_config(ROOT / "configs" / "reconfigure.yaml")
    over = [PhaseRecord(index=0, kind="split", start=0.0, end=8.0, ok=True),
            PhaseRecord(index=1, kind="disperse", start=8.05, end=27.6, ok=True),
            PhaseRecord(index=2, kind="hold", start=27.65, end=29.65, ok=True)]
    under_way = PhaseRecord(index=3, kind="reassemble", start=29.7)
    builder = Scenario(c).builder
    sc = Scenario(c, builder=builder, ledger=[*over, under_way])
    assert sc.builder is builder and sc.kind == "reassemble" and sc.record == under_way
    assert sc.records() == [*over, under_way] and not sc.done
    # a disperse under way begins anew (its goals drawn again)
    sc = Scenario(c, builder=builder, ledger=[over[0], PhaseRecord(index=1, kind="disperse",
                                                                   start=8.05)])
    assert sc.kind == "disperse" and sc.record is None and sc.records() == [over[0]]


def disperse_poses(seed: int, region_seed: int | None) -> list[list[float]]:
    """The goals a disperse phase sends, after a split of m1 <- m2 <- m3."""
    c = SwarmConfig.model_validate(base(
        start={"chain": ["m1", "m2", "m3"]}, sim={"seed": seed},
        scenario=[{"split": {}}, {"disperse": {"region": {"area": [6, 6],
                                                          "seed": region_seed}}}]))
    sc = Scenario(c)
    sc.step(0, 0.0, {m: state(c, m, 0, "docked" if m != "m1" else "idle",
                              {"m2": "m1", "m3": "m2"}.get(m)) for m in c.module_ids})
    sc.step(1, 0.05, {m: state(c, m, 1, "idle") for m in c.module_ids})
    assert sc.kind == "disperse"
    acts = sc.step(2, 0.1, {m: state(c, m, 2, "idle") for m in c.module_ids})
    return [a.pose for a in acts if a.kind == "assign"]


def test_a_regions_seed_decides_its_goals_and_without_one_the_runs_seed_does():
    assert disperse_poses(1, 5) == disperse_poses(2, 5) != disperse_poses(1, 6)
    assert disperse_poses(1, None) == disperse_poses(1, None) != disperse_poses(2, None)
    assert len(disperse_poses(1, None)) == 3
