"""The swarm heals: losses planned around, restarts, a coordinator that takes over — the pure
parts on their own, then one real chaos trial of each kind (real processes, real zenoh on
loopback, the real recording read back)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_chaos import free_chaos_port, processes_of  # tests/ is on pytest's path

from artpark_core.kinematics import slot_poses, state_in_frame
from artpark_core.robot import RobotParams
from artpark_protocol.config import SwarmConfig
from artpark_protocol.messages import ModuleState
from artpark_protocol.runtime import EXIT_BUSY
from artpark_swarm.chaos import draw_kills
from artpark_swarm.supervisor import failed
from coordinator.assembly import (
    STAGING_APART,
    STAGING_RUN,
    blocked_slot,
    clear_staging,
    plan_rest,
    run_blocked,
    staging_poses,
)
from coordinator.chain import ChainBuilder
from recorder.process import FLUSH_EVERY

ROOT = Path(__file__).resolve().parents[1]

# ---------------------------------------------------------------------------------------------
# pure parts


def config(modules: list[dict], **over: object) -> SwarmConfig:
    return SwarmConfig.model_validate({"swarm": "s", "modules": modules,
                                       "controller": {"name": "paper"}, **over})


def state(mid: str, q: list[float], step: int = 1, phase: str = "idle",
          leader: str | None = None, docked_to: str | None = None) -> ModuleState:
    return ModuleState(swarm="s", module=mid, step=step, sim_time=step * 0.05, q=q,
                       phase=phase, leader=leader, docked_to=docked_to)


FIVE = [{"id": "a", "x": 0.0, "y": 0.0}, {"id": "b", "x": -1.0, "y": 1.0},
        {"id": "c", "x": -1.5, "y": -1.0}, {"id": "d", "x": -2.5, "y": 1.2},
        {"id": "e", "x": -3.0, "y": -1.2}]


def test_plan_rest_keeps_the_front_and_orders_the_rest_by_least_travel() -> None:
    p = RobotParams()
    q = {m["id"]: np.array([m["x"], m["y"], 0.0, 0.0]) for m in FIVE}
    slots = slot_poses(q["a"], 4, p, p)
    # put e exactly on slot 2 and d exactly on slot 3: the plan behind [a, b] takes them so
    q["e"][:2], q["d"][:2] = slots[1][:2], slots[2][:2]
    order, cost = plan_rest(["a", "b"], ["c", "d", "e"], q, dict.fromkeys(q, p), p)
    assert order[:2] == ["a", "b"] and order[2:4] == ["e", "d"] and order[4] == "c"
    assert cost == pytest.approx(float(np.hypot(*(q["c"][:2] - slots[3][:2]))))


def test_a_lost_body_on_a_slot_or_its_approach_blocks_it() -> None:
    p = RobotParams()
    q = {"a": np.zeros(4), "x": np.zeros(4)}
    robots = dict.fromkeys(q, p)
    slot = slot_poses(q["a"], 1, p, p)[0]
    for back, blocks in ((0.0, True), (0.5, True), (1.5, False)):
        q["x"] = np.array([slot[0] - back, slot[1], 0.0, 0.0])
        assert (blocked_slot(["a", "b"], 1, q | {"b": np.zeros(4)}, robots | {"b": p}, p,
                             ["x"]) == 1) is blocks, back
    q["x"] = np.array([slot[0], slot[1] + 1.0, 0.0, 0.0])  # beside: clear
    assert blocked_slot(["a", "b"], 1, q | {"b": np.zeros(4)}, robots | {"b": p}, p,
                        ["x"]) is None


@pytest.mark.parametrize("back, side, toe_deg", [(0.9, 0.45, 0.0), (1.1, 0.3, 25.0)])
def test_a_staging_pose_whose_run_in_a_lost_body_blocks_moves_out_of_its_way(
        back: float, side: float, toe_deg: float) -> None:
    p = RobotParams()
    q = {"a": np.zeros(4)}
    robots = {"a": p, "x": p}
    slots = slot_poses(q["a"], 4, p, p)
    toe = np.radians(toe_deg)
    plain = staging_poses(slots, back, side, toe)
    assert np.array_equal(clear_staging(slots, back, side, q, robots, p, [], toe), plain)
    for j in range(4):
        for run in (0.0, 0.4, 0.8):  # on the pose, on the run in, at the pre-dock point
            x, y, h = plain[j]
            q["x"] = np.array([x - run * np.cos(h), y - run * np.sin(h), h, 0.0])
            assert run_blocked(plain[j], p, STAGING_RUN, q, robots, ["x"])
            got = clear_staging(slots, back, side, q, robots, p, ["x"], toe)
            for k in range(4):
                if run_blocked(plain[k], p, STAGING_RUN, q, robots, ["x"]):
                    assert not run_blocked(got[k], p, STAGING_RUN, q, robots, ["x"]), (j, k)
                    gaps = np.hypot(*(np.delete(got[:, :2], k, axis=0) - got[k, :2]).T)
                    assert gaps.min() >= STAGING_APART - 1e-12
                else:
                    assert np.array_equal(got[k], plain[k])
                # turned in by toe from whichever side it ended on (toe 0: along the slot)
                local = state_in_frame(np.array([*got[k], 0.0]), slots[k])
                assert abs(local[2]) == pytest.approx(toe, abs=1e-12)
                assert toe == 0 or np.sign(local[2]) == -np.sign(local[1])
    q["x"] = np.array([plain[1, 0] + 1.5, plain[1, 1] - 1.5, 0.0, 0.0])  # out of the way
    assert np.array_equal(clear_staging(slots, back, side, q, robots, p, ["x"], toe), plain)


def test_a_replan_stages_the_next_follower_clear_of_the_lost_body() -> None:
    """The chaos trial that did not assemble: c, lost on its way to its staging pose, lay on the
    point where the follower re-planned into c's place would first make for."""
    c = config(FIVE)
    states = {m: state(m, list(c.module(m).q0())) for m in c.module_ids}
    b = builder_with(states, ["a", "b", "c", "d", "e"])
    b.step(1, 0.05, states)
    old = dict(b.staging)
    x, y, h = old["c"]
    states["c"] = state("c", [x - 0.8 * np.cos(h), y - 0.8 * np.sin(h), h, 0.0], step=2)
    b.step(2, 0.1, states)
    b.lose("c", 0.1, "left")
    new_follower = b.order[2]
    robots = {m: c.robot_for(m) for m in c.module_ids}
    where = {m: np.asarray(s.q, dtype=float) for m, s in states.items()}
    pose = np.asarray(b.staging[new_follower])
    assert not run_blocked(pose, c.robot, STAGING_RUN, where, robots, ["c"])
    assert run_blocked(np.asarray(old["c"]), c.robot, STAGING_RUN, where, robots, ["c"])
    sent = [a for a in b.step(3, 0.15, states) if a.kind == "assign" and a.module == new_follower]
    assert sent and sent[0].task == "stage" and np.allclose(sent[0].pose, pose)


def builder_with(states: dict[str, ModuleState], order: list[str]) -> ChainBuilder:
    b = ChainBuilder(config(FIVE), order)
    b.step(0, 0.0, {m: s.model_copy(update={"step": 0, "sim_time": 0.0})
                    for m, s in states.items()})
    return b


def test_a_module_lost_before_docking_is_planned_around() -> None:
    c = config(FIVE)
    states = {m: state(m, list(c.module(m).q0())) for m in c.module_ids}
    b = builder_with(states, ["a", "b", "c", "d", "e"])
    actions = b.lose("c", 1.0, "left")
    assert "c" not in b.order and b.order[:2] == ["a", "b"] and sorted(b.order[2:]) == ["d", "e"]
    assert b.lost == {"c"} and b.replans[-1].module == "c"
    assert b.replans[-1].order == b.order
    assert any(a.event == "replan" for a in actions)
    assert not b.complete and not b.broken
    r = b.result(10, 0.5, "timeout")
    assert r.lost == ["c"] and [x.order for x in r.replans] == [b.order]


def test_a_module_lost_while_docked_stays_as_a_passive_link() -> None:
    c = config(FIVE)
    states = {m: state(m, list(c.module(m).q0())) for m in c.module_ids}
    b = builder_with(states, ["a", "b", "c", "d", "e"])
    from artpark_protocol.messages import DockRecord
    b.confirmed["b"] = DockRecord(follower="b", leader="a", sim_time=1.0, position_error=0.0,
                                  heading_error_deg=0.0)
    b.lose("b", 2.0, "left")
    assert b.order == ["a", "b", "c", "d", "e"] and b.replans == []
    assert b.stationary("b")  # c may still dock to it


def test_a_lost_body_behind_the_docked_tail_splits_the_chain_to_plan_it_anew() -> None:
    """The chaos trials that could not assemble: c died on its final approach, its body on the
    slot behind b, which was docked already. The chain splits and is planned anew."""
    c = config(FIVE)
    robots = {m: c.robot_for(m) for m in c.module_ids}
    states = {m: state(m, list(c.module(m).q0())) for m in c.module_ids}
    b = builder_with(states, ["a", "b", "c", "d", "e"])
    from artpark_protocol.messages import DockRecord
    slots = slot_poses(np.asarray(states["a"].q), 2, c.robot, c.robot)
    states["b"] = state("b", [*slots[0], 0.0], step=2, phase="docked", docked_to="a")
    x, y, h = slots[1]
    states["c"] = state("c", [x - 0.3 * np.cos(h), y - 0.3 * np.sin(h), h, 0.0], step=2,
                        phase="docking", leader="b")
    b.step(2, 0.1, states)
    b.confirmed["b"] = DockRecord(follower="b", leader="a", sim_time=0.1, position_error=0.0,
                                  heading_error_deg=0.0)
    actions = b.lose("c", 0.1, "left")
    undock = [a for a in actions if a.kind == "assign"]
    assert [(a.module, a.task, a.leader) for a in undock] == [("b", "undock", "a")]
    assert b.splitting == {"b": "a"} and "b" in b.confirmed
    # still docked at the next step: nothing else is assigned meanwhile
    states["b"] = states["b"].model_copy(update={"step": 3})
    assert not [a for a in b.step(3, 0.15, {"b": states["b"]}) if a.kind == "assign"]
    states["b"] = state("b", [*slots[0], 0.0], step=4, phase="idle")
    actions = b.step(4, 0.2, {m: s for m, s in states.items() if m != "c"})
    assert b.splitting == {} and "b" not in b.confirmed and ("b", "a") in b.released
    assert b.replans[-1].cause == "split" and sorted(b.order) == ["a", "b", "d", "e"]
    where = {m: np.asarray(s.q, dtype=float) for m, s in states.items()}
    assert blocked_slot(b.order, 1, where, robots, c.robot, ["c"]) is None
    tasks = {a.module: a.task for a in actions if a.kind == "assign"}
    assert tasks.pop(b.head) == "hold"
    assert set(tasks) == set(b.order[1:]) and set(tasks.values()) <= {"stage", "dock"}
    assert ("b", "a") in b.allowed_pairs()  # still touching: exempt until apart


def test_a_module_back_in_time_keeps_its_place_one_back_later_is_planned_in() -> None:
    c = config(FIVE)
    states = {m: state(m, list(c.module(m).q0())) for m in c.module_ids}
    b = builder_with(states, ["a", "b", "c", "d", "e"])
    b.fault("d", 1.0, "left", "d left")
    assert "d" in b.gone and b.order == ["a", "b", "c", "d", "e"]
    b.rejoin("d", 1.5)
    assert "d" not in b.gone and b.order == ["a", "b", "c", "d", "e"] and b.replans == []
    b.fault("d", 2.0, "left", "d left")
    b.lose("d", 2.0, "left")
    assert "d" not in b.order
    b.rejoin("d", 3.0)
    assert "d" in b.order and b.lost == set() and b.replans[-1].cause == "rejoined"


def test_every_module_lost_is_broken() -> None:
    c = config(FIVE[:2])
    states = {m: state(m, list(c.module(m).q0())) for m in c.module_ids}
    b = ChainBuilder(c, ["a", "b"])
    b.step(0, 0.0, {m: s.model_copy(update={"step": 0, "sim_time": 0.0})
                    for m, s in states.items()})
    b.lose("a", 1.0, "left")
    assert not b.broken
    b.lose("b", 1.0, "left")
    assert b.broken


@pytest.mark.parametrize(("role", "code", "restart"), [
    ("module", -9, True), ("module", 1, True), ("module", 0, False), ("module", 2, False),
    ("recorder", -9, True), ("recorder", 0, False), ("coordinator", -9, True),
    ("coordinator", 1, False), ("coordinator", 0, False), ("module", None, False),
    ("coordinator", EXIT_BUSY, True), ("module", EXIT_BUSY, True)])
def test_what_counts_as_a_failure_worth_a_restart(role: str, code: int | None,
                                                  restart: bool) -> None:
    assert failed(role, code) is restart


# ---------------------------------------------------------------------------------------------
# one real trial of each kind


def trial_config(tmp_path: Path, config: str | dict = "3mod.yaml",
                 supervision: dict | None = None, realtime: float = 0.0) -> Path:
    """A shipped config (by name) or ``config`` itself (a dict), written to ``tmp_path`` on a
    port of this file's own and under a swarm name of this test process's."""
    if isinstance(config, dict):
        data, config = json.loads(json.dumps(config)), "config.yaml"
    else:
        data = yaml.safe_load((ROOT / "configs" / config).read_text())
    data["supervision"] = {**(data.get("supervision") or {}), **(supervision or {})}
    data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{free_chaos_port()}"]
    data["swarm"] = f"heal{os.getpid()}"
    if realtime:
        data["sim"]["realtime"] = realtime
    cfg = tmp_path / config
    cfg.write_text(yaml.safe_dump(data))
    return cfg


def chaos(tmp_path: Path, *args: str, realtime: float = 0.0, config: str | dict = "3mod.yaml",
          seed: int = 2, supervision: dict | None = None) -> dict:
    """One chaos trial of a shipped config (by name) or of ``config`` itself (a dict)."""
    cfg = trial_config(tmp_path, config, supervision, realtime)
    out = tmp_path / "out"
    try:
        r = subprocess.run([sys.executable, "-m", "artpark_swarm.cli", "chaos", str(cfg),
                            "--trials", "1", "--seed", str(seed), "--json", "--out", str(out),
                            *args],
                           capture_output=True, text=True, timeout=240, cwd=ROOT,
                           stdin=subprocess.DEVNULL)
        assert r.returncode in (0, 1), (r.returncode, r.stderr[-2000:])
        report = json.loads(r.stdout)
        assert processes_of(out) == []
        assert report["total"]["left_running"] == 0
        return report
    finally:
        for pid in processes_of(out):
            try:
                os.kill(pid, 9)
            except ProcessLookupError:
                pass


RECORDER_LAG = 5
"""``supervision.recorder_lag`` of the recorder trial: tighter than the default."""


def summary_of(trial: dict) -> dict:
    return json.loads((Path(trial["run_dir"]) / "summary.json").read_text())


def test_a_killed_module_is_restarted_and_the_full_chain_assembles(tmp_path: Path) -> None:
    report = chaos(tmp_path, "--kill", "module", "--restart", "on-failure", "--window", "2s,6s")
    (trial,) = report["trials"]
    (kill,) = trial["kills"]
    assert kill["killed"], (kill, trial["reason"])
    assert trial["restarts"] == 1
    assert trial["outcome"] == "full" and trial["lost"] == []
    assert kill["recovery_via"] == "rejoined"
    run = json.loads((Path(trial["run_dir"]) / "run.json").read_text())
    names = [p["name"] for p in run["processes"]]
    assert names.count(kill["target"]) == 2  # the killed instance and its restart
    assert trial["recordings_verified"] == trial["recordings_total"]


def test_a_module_lost_for_good_is_listed_and_planned_around(tmp_path: Path) -> None:
    report = chaos(tmp_path, "--kill", "module", "--restart", "never", "--window", "2s,6s")
    (trial,) = report["trials"]
    (kill,) = trial["kills"]
    assert kill["killed"], (kill, trial["reason"])
    s = summary_of(trial)
    assert trial["restarts"] == 0 and s["lost"] == [kill["target"]]
    assert not s["full_chain"]
    if s["assembled"]:  # the reduced chain: every module still alive in it
        assert sorted(s["chain"]) == sorted({"m1", "m2", "m3"} - {kill["target"]}) or (
            kill["target"] in s["chain"])  # a module lost while docked stays a passive link


def test_a_body_dead_behind_the_docked_tail_splits_the_chain_and_the_rest_assemble(
        tmp_path: Path) -> None:
    """configs/5mod.yaml with m3 killed for good on its final approach behind the docked m2
    (one of the chaos bench's trials): its body blocks the one slot the chain can grow at."""
    seed = next(s for s in range(1000)  # the first chaos seed whose one kill picks m3 of five
                if int(draw_kills(s, 1, 1, 0.0, 1.0, ["module"])[0].pick * 5) == 2)
    report = chaos(tmp_path, "--kill", "module", "--restart", "never", "--window",
                   "14.2s,14.3s", config="5mod.yaml", seed=seed)
    (trial,) = report["trials"]
    (kill,) = trial["kills"]
    assert kill["killed"] and kill["target"] == "m3", (kill, trial["reason"])
    s = summary_of(trial)
    causes = [r["cause"] for r in s["replans"]]
    assert causes == ["left", "split"], s["replans"]
    assert s["assembled"] and s["lost"] == ["m3"] and sorted(s["chain"]) == ["m1", "m2", "m4",
                                                                            "m5"]
    assert s["collisions"] == [] and s["clean"]
    assert s["chain"] == s["replans"][-1]["order"]


def test_a_killed_coordinator_is_restarted_and_takes_the_run_over(tmp_path: Path) -> None:
    report = chaos(tmp_path, "--kill", "coordinator", "--restart", "on-failure")
    ref, (trial,) = report["reference"], report["trials"]
    (kill,) = trial["kills"]
    assert kill["killed"], (kill, trial["reason"])
    assert kill["recovery_via"] == "resumed"
    assert trial["outcome"] == "full"
    s, r = summary_of(trial), summary_of(ref)
    assert len(s["resumes"]) == 1
    before = [d for d in r["docks"] if d["sim_time"] < kill["sim_time"]]
    assert [d for d in s["docks"] if d["sim_time"] < kill["sim_time"]] == before
    # the recorder waited the gap out: one recording, nothing missing
    assert trial["recordings_verified"] == trial["recordings_total"] == 1
    assert trial["steps_missing"] == 0


def test_a_hung_coordinator_is_killed_by_its_launcher_and_restarted_and_takes_the_run_over(
        tmp_path: Path) -> None:
    """The coordinator hangs mid-run (SIGSTOP: its process lives, its hub stops answering):
    the launcher sees its main thread not run for ``HUNG_STILL`` s (before zenoh's lease would
    end its sessions and take its token), kills it and restarts it, and the new one takes the
    run over. (Before, nothing noticed: the members gave up on the hub, were restarted until
    their restarts ran out, and the run never ended.)"""
    from artpark_swarm.up import HUNG_STILL

    report = chaos(tmp_path, "--kill", "coordinator", "--hang", "--restart", "on-failure",
                   "--window", "2s,6s")
    (trial,) = report["trials"]
    (kill,) = trial["kills"]
    assert kill["killed"] and kill["target"] == "coordinator", (kill, trial["reason"])
    assert trial["outcome"] == "full" and trial["restarts"] == 1
    assert kill["recovery_via"] == "resumed"
    up_err = (Path(trial["run_dir"]) / "up.err").read_text()
    assert up_err.count(f"coordinator hung (it did not run for {HUNG_STILL:g} s): killed") == 1
    assert "coordinator hung (its hub stopped answering)" not in up_err  # (sooner than that)
    assert len(summary_of(trial)["resumes"]) == 1
    table = (tmp_path / "out" / "table.txt").read_text()
    assert "hung (sim time)" in table and "1/1 hung" in table and "killed" not in table


SPIN_ONCE = """\
# Made by tests/test_healing.py: the coordinator's step spins in an endless loop once, at the
# first step at or after 2 s of sim time (the marker file says it did).
import os

marker = os.environ.get("ARTPARK_SPIN_ONCE")
if marker:
    import coordinator.scenario as scenario

    step = scenario.Scenario.step

    def spinning_step(self, k, t, states):
        if t >= 2.0 and not os.path.exists(marker):
            open(marker, "w").close()
            while True:
                pass
        return step(self, k, t, states)

    scenario.Scenario.step = spinning_step
"""


def test_a_coordinator_in_an_endless_loop_ends_itself_is_restarted_and_takes_the_run_over(
        tmp_path: Path) -> None:
    """The coordinator's main thread spins (its zenoh threads, its token and its hub all live
    on, so neither of the launcher's rules sees it): its watchdog logs the stack and ends the
    process, the launcher restarts it and the new one takes the run over."""
    from coordinator.process import BUSY_TIMEOUT

    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(SPIN_ONCE)
    cfg = trial_config(tmp_path)
    out, marker = tmp_path / "run", tmp_path / "spun"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(site), *filter(None, [os.environ.get("PYTHONPATH")])]),
        "ARTPARK_SPIN_ONCE": str(marker)}
    try:
        r = subprocess.run([sys.executable, "-m", "artpark_swarm.cli", "up", str(cfg),
                            "--json", "--out", str(out)], capture_output=True, text=True,
                           timeout=240, cwd=ROOT, stdin=subprocess.DEVNULL, env=env)
        assert processes_of(out) == []
    finally:
        for pid in processes_of(out):
            os.kill(pid, signal.SIGKILL)
    assert marker.exists()  # it did spin
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout)
    assert s["assembled"] and s["full_chain"] and s["lost"] == []
    assert s["restarts"] == {"coordinator": 1} and len(s["resumes"]) == 1
    assert "coordinator ended (its main thread was busy in an endless loop" in r.stderr
    log = (out / "logs" / "coordinator.log").read_text()
    assert log.count("main thread busy for") == 1
    busy = float(log.split("main thread busy for ")[1].split(" s")[0])
    assert BUSY_TIMEOUT <= busy < BUSY_TIMEOUT + 2.0
    assert "in spinning_step" in log  # the stack names the loop


def test_a_coordinator_and_a_recorder_that_hang_after_done_are_killed_and_the_run_ends(
        tmp_path: Path) -> None:
    """The coordinator and the recorder hang once the coordinator has said ``done`` (SIGSTOP
    while it waits for the others to leave, and the recorder finishes its recording): the
    launcher kills the coordinator when it is still there ``DONE_EXIT`` s after ``done`` (not
    restarted: the result is in), then the recorder once its main thread has not run for
    ``HUNG_STILL`` s while the launcher waits for it — a ``recording`` fault, exit 1, the
    cut file repaired — and ends the run with the result it had, nothing left running.
    (Before, ``up`` waited for the coordinator for ever, and for a hung recorder 300 s.)"""
    from artpark_swarm.chaos import verify_recording
    from artpark_swarm.up import DONE_EXIT, GRACE, HUNG_STILL

    data = yaml.safe_load((ROOT / "configs" / "3mod.yaml").read_text())
    data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{free_chaos_port()}"]
    data["swarm"] = f"hangdone{os.getpid()}"
    cfg, out = tmp_path / "3mod.yaml", tmp_path / "run"
    cfg.write_text(yaml.safe_dump(data))
    up = subprocess.Popen([sys.executable, "-m", "artpark_swarm.cli", "up", str(cfg), "--out",
                           str(out), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True, cwd=ROOT, stdin=subprocess.DEVNULL)
    try:
        log = out / "logs" / "coordinator.log"
        deadline = time.monotonic() + 120
        while not (log.exists() and "done: " in log.read_text()):
            assert up.poll() is None and time.monotonic() < deadline, "no done"
            time.sleep(0.02)
        pids = {p["role"]: p["pid"]
                for p in json.loads((out / "run.json").read_text())["processes"]}
        os.kill(pids["coordinator"], signal.SIGSTOP)
        os.kill(pids["recorder"], signal.SIGSTOP)
        t0 = time.monotonic()
        stdout, stderr = up.communicate(timeout=DONE_EXIT + 90)
        took = time.monotonic() - t0
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
        for pid in processes_of(out):
            os.kill(pid, signal.SIGKILL)
    assert up.returncode == 1, stderr[-2000:]  # the recording is cut
    summary = json.loads(stdout)
    assert summary["full_chain"]
    assert ("recorder", "recording") in {(f["module"], f["kind"]) for f in summary["faults"]}
    assert f"coordinator still there {DONE_EXIT:g} s after done: killed" in stderr
    assert f"the recorder did not run for {HUNG_STILL:g} s after the run (hung)" in stderr
    assert DONE_EXIT + HUNG_STILL - 1 < took < DONE_EXIT + GRACE + HUNG_STILL + 30
    assert processes_of(out) == []
    run = json.loads((out / "run.json").read_text())
    names = [p["name"] for p in run["processes"]]
    assert names.count("coordinator") == 1 and names.count("recorder") == 1  # not restarted
    assert [Path(p).name for p in summary["recordings"]] == ["recording.rrd"]
    assert verify_recording(out / "recording.rrd")  # repaired: every chunk it had written
    assert "Traceback" not in stderr


def test_a_killed_recorder_is_followed_by_one_that_continues_the_recording(
        tmp_path: Path) -> None:
    report = chaos(tmp_path, "--kill", "recorder", "--restart", "on-failure", "--window", "2s,6s",
                   supervision={"recorder_lag": RECORDER_LAG})
    (trial,) = report["trials"]
    (kill,) = trial["kills"]
    assert kill["killed"], (kill, trial["reason"])
    assert trial["restarts"] == 1 and trial["outcome"] == "full"
    assert trial["recordings_total"] == 2 == trial["recordings_verified"]  # both verify
    s = summary_of(trial)
    assert [Path(p).name for p in s["recordings"]] == ["recording.rrd", "recording.1.rrd"]
    # what is missing is the lost recorder's unwritten tail, up to the kill and the few steps
    # the coordinator made before it saw the recorder gone (its liveliness: milliseconds, a
    # few lockstep steps): the clock then held until the new recorder was there, which has
    # every step after it
    kill_step = round(kill["sim_time"] / 0.05)
    assert trial["steps_missing_ranges"]
    assert max(b for _, b in trial["steps_missing_ranges"]) <= kill_step + 10
    # and before the kill no more than the recorder may lag (the clock waits for it) and what
    # it took in the last flush periods (the run's own pace)
    pace = trial["steps"] / trial["loop_wall_time"]  # steps per wall second
    lag = RECORDER_LAG + math.ceil(pace * 2 * FLUSH_EVERY) + 2
    assert min(a for a, _ in trial["steps_missing_ranges"]) >= kill_step - lag, (lag, trial)
    assert s["recording_missing"] == trial["steps_missing_ranges"]  # up's summary says so too


def test_a_hung_recorder_is_stalled_killed_and_followed_by_one_that_continues(
        tmp_path: Path) -> None:
    """The recorder hangs mid-run (SIGSTOP: its token stays). The clock runs on until it is
    ``recorder_lag`` steps behind, then holds; it takes no Tick for ``step_timeout``: stalled,
    killed by the launcher, restarted, and the new one records on. (Before, the clock gave up
    waiting for it after ``rejoin_timeout``, the rest of the run went unrecorded, and ``up``
    waited 300 s for it at the end.)"""
    report = chaos(tmp_path, "--kill", "recorder", "--hang", "--restart", "on-failure",
                   "--window", "2s,6s", supervision={"recorder_lag": RECORDER_LAG})
    (trial,) = report["trials"]
    (kill,) = trial["kills"]
    assert kill["killed"], (kill, trial["reason"])
    assert trial["exit_code"] == 0 and not trial["timed_out"]
    assert trial["restarts"] == 1 and trial["outcome"] == "full"
    assert trial["recordings_total"] == 2 == trial["recordings_verified"]
    up_err = (Path(trial["run_dir"]) / "up.err").read_text()
    assert up_err.count("recorder stalled: killed") == 1
    faults = {(f["module"], f["kind"]) for f in summary_of(trial)["faults"]}
    assert ("recorder", "stalled") in faults
    # missing: what it had taken but not written at the hang, and the recorder_lag steps the
    # clock ran on without it; the new recorder has every step after those
    hang_step = round(kill["sim_time"] / 0.05)
    pace = trial["steps"] / (trial["loop_wall_time"] - kill["recovery_s"])  # (not held)
    unwritten = RECORDER_LAG + math.ceil(pace * 2 * FLUSH_EVERY) + 2
    ranges = trial["steps_missing_ranges"]
    assert ranges and max(b for _, b in ranges) <= hang_step + RECORDER_LAG + 10, trial
    assert min(a for a, _ in ranges) >= hang_step - unwritten, (unwritten, trial)
    assert summary_of(trial)["recording_missing"] == ranges  # up's summary says so too


def test_without_a_coordinator_the_result_comes_from_the_last_chain_message() -> None:
    from artpark_protocol.messages import Chain, DockRecord
    from artpark_swarm.progress import Progress
    from artpark_swarm.up import from_ledger

    c = config(FIVE[:3])
    p = Progress(c)
    assert from_ledger(p, "coordinator lost", "gone").chain == []
    dock = DockRecord(follower="b", leader="a", sim_time=2.0, position_error=1e-4,
                      heading_error_deg=0.1)
    for step, links in ((10, []), (40, [("b", "a")])):
        p.on(Chain(swarm="s", module="coordinator", step=step, sim_time=step * 0.05, head="a",
                   links=links, order=["a", "b", "c"], docks=[dock] if links else []))
    p.on(state("c", [-1.5, -1.0, 0.0, 0.0], step=41))
    r = from_ledger(p, "coordinator lost", "the coordinator was lost and not restarted")
    assert not r.assembled and r.chain == ["a", "b"] and r.order == ["a", "b", "c"]
    assert r.docks == [dock] and r.steps == 42 and r.reason == "coordinator lost"
    assert [f.kind for f in r.faults] == ["lost"] and r.faults[0].module == "coordinator"


# A chain of four that starts docked and drives an S-curve, 20 s simulated (the couplers pinned)
DRIVE: dict = {
    "swarm": "drive", "zenoh": {"listen": ["tcp/127.0.0.1:7447"]},
    "sim": {"dt": 0.01, "control_period": 0.05, "duration": 60.0, "seed": 1},
    "robot": {"limits": {"v_max": 0.3, "omega_max": 1.0, "phi_max_deg": 45.0}},
    "start": {"chain": ["m1", "m2", "m3", "m4"]},
    "scenario": [{"drive": {"speed": 0.1, "length": 2.0,
                            "curvature": [[0.0, 0.0], [0.5, 1.0], [1.5, -1.0], [2.0, 0.0]]}}],
}


@pytest.fixture(scope="module")
def undisturbed_drive(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The summary of :data:`DRIVE` run by ``up`` without a kill."""
    folder = tmp_path_factory.mktemp("drive")
    data = {**DRIVE, "zenoh": {"listen": [f"tcp/127.0.0.1:{free_chaos_port()}"]},
            "swarm": f"calm{os.getpid()}"}
    cfg = folder / "drive.yaml"
    cfg.write_text(yaml.safe_dump(data))
    r = subprocess.run([sys.executable, "-m", "artpark_swarm.cli", "up", str(cfg), "--out",
                        str(folder / "run"), "--json"], capture_output=True, text=True,
                       timeout=240, cwd=ROOT, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr[-2000:]
    assert processes_of(folder / "run") == []
    return json.loads(r.stdout)


@pytest.mark.parametrize("link", [0, 2], ids=["head", "middle"])
def test_a_link_killed_mid_drive_comes_back_where_it_was_and_no_coupler_opens(
        tmp_path: Path, link: int, undisturbed_drive: dict) -> None:
    """The head or a middle link of a driving chain killed and restarted: while it is away
    the clock and the modules behind it wait, and its restart takes again the steps its lost
    process made (on its leader's motions, or the head on its path): the drive is the
    undisturbed one to the last figure — every coupler gap, slip and the off-tracking. (Before,
    a killed link's body stood while the chain drove on: couplers 5–20 mm apart.)"""
    seed = next(s for s in range(1000)  # the first chaos seed whose one kill picks this link
                if int(draw_kills(s, 1, 1, 0.0, 1.0, ["module"])[0].pick * 4) == link)
    report = chaos(tmp_path, "--kill", "module", "--restart", "on-failure", "--window",
                   "4s,16s", config=DRIVE, seed=seed)
    (trial,) = report["trials"]
    (kill,) = trial["kills"]
    assert kill["killed"] and kill["target"] == f"m{link + 1}", (kill, trial["reason"])
    assert trial["outcome"] == "full" and kill["recovery_via"] == "rejoined"
    s, calm = summary_of(trial), undisturbed_drive
    (drive,), (calm_drive,) = s["phases"], calm["phases"]
    assert drive["ok"], drive["reason"]
    assert drive["drive"] == calm_drive["drive"] and s["steps"] == calm["steps"]
    assert [(f["module"], f["kind"]) for f in s["faults"]] == [(kill["target"], "left")]


@pytest.mark.parametrize("link", [1, 3], ids=["middle", "tail"])
def test_a_hung_link_mid_drive_is_stalled_killed_and_comes_back_where_it_was(
        tmp_path: Path, link: int, undisturbed_drive: dict) -> None:
    """A link of a driving chain hangs (SIGSTOP: its connections and its token stay): the
    modules behind it wait for its motion while it is there, the coordinator stalls it alone
    after ``step_timeout`` — not the links waiting behind it — and waits in that step for its
    restart, the launcher kills and restarts it, and it takes again the steps it missed: the
    drive is the undisturbed one. (Before, its followers stood after a quarter of
    ``step_timeout`` and the step ended without it: a coupler 5.0–5.1 mm apart, 10 of 10.)"""
    seed = next(s for s in range(1000)
                if int(draw_kills(s, 1, 1, 0.0, 1.0, ["module"])[0].pick * 4) == link)
    report = chaos(tmp_path, "--kill", "module", "--hang", "--restart", "on-failure",
                   "--window", "4s,16s", config=DRIVE, seed=seed)
    assert report["signal"] == "SIGSTOP"
    (trial,) = report["trials"]
    (kill,) = trial["kills"]
    assert kill["killed"] and kill["target"] == f"m{link + 1}", (kill, trial["reason"])
    assert trial["outcome"] == "full" and trial["restarts"] == 1
    s, calm = summary_of(trial), undisturbed_drive
    (drive,), (calm_drive,) = s["phases"], calm["phases"]
    assert drive["ok"], drive["reason"]
    assert drive["drive"] == calm_drive["drive"] and s["steps"] == calm["steps"]
    assert [(f["module"], f["kind"]) for f in s["faults"]] == [(kill["target"], "stalled")]


def kill_targets(seed: int, kills: int, modules: list[str]) -> list[str]:
    """The modules a chaos trial (trial 1 of ``seed``, ``kills`` kills of modules at one step)
    hits, in kill order: each among the ones still alive (:func:`choose_target`)."""
    pool, out = sorted(modules), []
    for kill in draw_kills(seed, 1, kills, 0.0, 1.0, ["module"]):
        out.append(pool.pop(min(int(kill.pick * len(pool)), len(pool) - 1)))
    return out


def test_three_links_killed_at_once_mid_drive_come_back_where_they_were(
        tmp_path: Path, undisturbed_drive: dict) -> None:
    """The tail, its leader and theirs killed in one step of a drive, in that order (so the
    launcher starts the tail again first): each restarted follower waits until its leader is
    back and has taken its own steps again, then takes its own on the leader's motions — the
    drive is the undisturbed one. (Before, a follower back before its leader found no motions
    to take its missed steps on, and its coupler opened by a step or two: 5–10 mm.)"""
    seed = next(s for s in range(1000) if kill_targets(s, 3, ["m1", "m2", "m3", "m4"])
                == ["m4", "m3", "m2"])
    report = chaos(tmp_path, "--kill", "module", "--kills-per-trial", "3", "--restart",
                   "on-failure", "--window", "8s,8.02s", config=DRIVE, seed=seed)
    (trial,) = report["trials"]
    assert [k["target"] for k in trial["kills"]] == ["m4", "m3", "m2"]
    assert all(k["killed"] and k["recovery_via"] == "rejoined" for k in trial["kills"])
    assert trial["outcome"] == "full", trial["reason"]
    s, calm = summary_of(trial), undisturbed_drive
    (drive,), (calm_drive,) = s["phases"], calm["phases"]
    assert drive["ok"], drive["reason"]
    assert drive["drive"] == calm_drive["drive"] and s["steps"] == calm["steps"]
    assert sorted(f["module"] for f in s["faults"]) == ["m2", "m3", "m4"]


def test_the_coordinator_killed_mid_drive_loses_no_motion_and_no_coupler_opens(
        tmp_path: Path, undisturbed_drive: dict) -> None:
    """The coordinator — and with it the hub — killed in a step of a drive: a motion on its
    way dies with the hub, and the leader, which has made that step, does not send it again;
    its follower, late for it, asks the leader's history, and no link stands a step. The new
    coordinator begins the drive phase anew from where the chain stands (DESIGN §5), so its
    record starts there; its couplers are as close as undisturbed and the run as long. (Before,
    the followers of the step stood: couplers 5.04 mm apart, the drive failed.)"""
    report = chaos(tmp_path, "--kill", "coordinator", "--restart", "on-failure", "--window",
                   "8s,8.02s", config=DRIVE, seed=5)
    (trial,) = report["trials"]
    (kill,) = trial["kills"]
    assert kill["killed"] and kill["target"] == "coordinator", (kill, trial["reason"])
    assert trial["outcome"] == "full", trial["reason"]
    s, calm = summary_of(trial), undisturbed_drive
    (drive,), (calm_drive,) = s["phases"], calm["phases"]
    assert drive["ok"], drive["reason"]
    assert drive["drive"]["max_gap"] <= calm_drive["drive"]["max_gap"]
    assert s["steps"] == calm["steps"] and s["faults"] == []


@pytest.mark.parametrize(("seed", "link"), [(5, "m4"), (14, "m1")], ids=["tail", "head"])
def test_the_coordinator_and_a_link_killed_in_one_step_of_a_drive_come_back_exactly(
        tmp_path: Path, undisturbed_drive: dict, seed: int, link: str) -> None:
    """The coordinator and a link of the driving chain killed in the same step: the link's
    restart has no status to give the new coordinator, which tells it the task every link of
    a drive has (behind the module ahead of it) and the step the swarm is in — the last Tick a
    member took, which may be one past its last state (it answered mid-step); so the link takes
    again the steps its lost process made and its place is kept for the drive begun anew.
    (Before, the link came back with no task and the step before the swarm's: the tail was
    left behind, 1.18 m; the head's first follower stood a step, 5.05 mm.)"""
    report = chaos(tmp_path, "--kill", "module,coordinator", "--kills-per-trial", "2",
                   "--restart", "on-failure", "--window", "8s,8.02s", config=DRIVE, seed=seed)
    (trial,) = report["trials"]
    assert sorted(k["target"] for k in trial["kills"]) == sorted(["coordinator", link])
    assert all(k["killed"] for k in trial["kills"]), trial["reason"]
    assert trial["outcome"] == "full", trial["reason"]
    s, calm = summary_of(trial), undisturbed_drive
    (drive,), (calm_drive,) = s["phases"], calm["phases"]
    assert drive["ok"], drive["reason"]
    assert drive["drive"]["max_gap"] <= calm_drive["drive"]["max_gap"]
    assert s["steps"] == calm["steps"]
    assert [(f["module"], f["kind"]) for f in s["faults"]] == [(link, "left")]


def test_a_run_that_ends_while_a_module_restarts_waits_for_it(tmp_path: Path) -> None:
    """The head killed a few steps before the last dock: the chain assembles around its body
    while it restarts, and the run, its scenario over, waits for it (its place is kept) before
    ``done`` — it ends in the chain, not lost. (Before, ``done`` came first: the summary listed
    it lost, the outcome "reduced", and its restart was never made.)"""
    seed = next(s for s in range(1000)  # the first chaos seed whose one kill picks the head
                if int(draw_kills(s, 1, 1, 0.0, 1.0, ["module"])[0].pick * 3) == 0)
    report = chaos(tmp_path, "--kill", "module", "--restart", "on-failure", "--window",
                   "0.95,0.99", seed=seed)
    (trial,) = report["trials"]
    (kill,) = trial["kills"]
    assert kill["killed"] and kill["target"] == "m1", (kill, trial["reason"])
    assert trial["outcome"] == "full" and trial["restarts"] == 1, trial["reason"]
    s = summary_of(trial)
    assert s["lost"] == [] and s["full_chain"] and s["chain"] == ["m1", "m2", "m3"]
    assert [(f["module"], f["kind"]) for f in s["faults"]] == [("m1", "left")]
