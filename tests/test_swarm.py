"""Integration tests of the swarm: real processes, real zenoh on loopback.

Each test gets its own swarm name and hub port; every process started is stopped in a
``finally`` (the launcher's whole tree, by the pids it lists in run.json). Waits are on
conditions with deadlines, never on sleeps.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from artpark_core.kinematics import rear_heading
from artpark_protocol.config import SwarmConfig, load_config
from coordinator.chain import ChainBuilder

RUN_TIMEOUT = 120.0
ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def write_config(tmp: Path, external: tuple[str, ...] = (), **sim: Any) -> Path:
    """A small, quick swarm: three modules close behind each other, noisy beacons.
    ``external``: modules that ``up`` does not start."""
    name = f"t{uuid.uuid4().hex[:10]}"
    cfg = {
        "swarm": name,
        "zenoh": {"listen": [f"tcp/127.0.0.1:{free_port()}"]},
        "sim": {"dt": 0.01, "control_period": 0.05, "duration": 60.0, "seed": 3,
                "step_timeout": 5.0, "join_timeout": 60.0, **sim},
        "robot": {"limits": {"v_max": 0.3, "omega_max": 1.0, "phi_max_deg": 60.0}},
        "controller": {"name": "docking"},
        "perception": {"feedback": "beacons", "sigma_deg": 0.1, "max_range": 5.0},
        "modules": [
            {"id": "m1", "x": 0.0, "y": 0.0, "psi_deg": 0.0},
            {"id": "m2", "x": -0.9, "y": 0.35, "psi_deg": -10.0},
            {"id": "m3", "x": -1.6, "y": -0.3, "psi_deg": 15.0},
        ],
        "assembly": {"head": "auto", "order": "auto"},
    }
    for m in cfg["modules"]:
        m["external"] = m["id"] in external
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "artpark_swarm.cli", *args]


def pid_alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie (/proc, no psutil)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def wait_for(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def run_pids(run_dir: Path) -> list[int]:
    try:
        info = json.loads((run_dir / "run.json").read_text())
    except (OSError, ValueError):
        return []
    return [p["pid"] for p in info.get("processes", [])]


def kill_tree(launcher: subprocess.Popen, run_dir: Path) -> None:
    """Whatever is still running from this run: kill it (test cleanup)."""
    if launcher.poll() is None:
        launcher.kill()
        launcher.wait(timeout=10)
    for pid in run_pids(run_dir):
        if pid_alive(pid):
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


@pytest.fixture
def swarm_run(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen]]:
    """Start ``artpark-swarm up`` in the background; everything is killed afterwards."""
    started: list[tuple[subprocess.Popen, Path]] = []

    def start(cfg: Path, out: Path, *extra: str, **popen: Any) -> subprocess.Popen:
        p = subprocess.Popen(cli("up", str(cfg), "--out", str(out), "--json", *extra),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)
        started.append((p, out))
        return p

    try:
        yield start
    finally:
        for p, out in started:
            kill_tree(p, out)


def finish(p: subprocess.Popen) -> tuple[int, dict[str, Any], str]:
    out, err = p.communicate(timeout=RUN_TIMEOUT)
    return p.returncode, json.loads(out) if out.strip() else {}, err


def comparable(summary: dict[str, Any]) -> dict[str, Any]:
    s = json.loads(json.dumps(summary))
    for k in ("wall_time", "recording", "recordings", "cpu"):
        s.pop(k)
    for m in s["modules"].values():
        m.pop("pid")
    return s


def rrd_contents(path: Path) -> tuple[set[str], set[str]]:
    """(entity paths, timeline names) of a recording, read with Rerun's own reader."""
    from rerun.chunk import RrdReader

    entities: set[str] = set()
    timelines: set[str] = set()
    for chunk in RrdReader(path).stream():
        entities.add(chunk.entity_path)
        timelines.update(chunk.timeline_names)
    return entities, timelines


def rrd_verify(path: Path) -> subprocess.CompletedProcess:
    # CI=1: the rerun CLI sends no usage analytics (network: loopback only).
    return subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(path)],
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, "CI": "1"})


# ---------------------------------------------------------------------------------------------


def test_3mod_assembles_deterministically_with_a_full_recording(tmp_path, swarm_run):
    # two swarms at once, identical but for their names and ports
    cfg_path, twin = write_config(tmp_path), write_config(tmp_path)
    config = load_config(cfg_path)
    runs = [swarm_run(cfg_path, tmp_path / "a"), swarm_run(twin, tmp_path / "b")]
    results = [finish(p) for p in runs]
    (code_a, a, err_a), (code_b, b, _) = results
    assert code_a == 0, err_a
    assert code_b == 0
    assert a["assembled"] and len(a["chain"]) == 3 and not a["faults"]
    assert sorted(a["chain"]) == ["m1", "m2", "m3"]
    # from the truth: each follower's front coupler at its leader's rear coupler, aligned
    for follower, leader in zip(a["chain"][1:], a["chain"], strict=False):
        f, lead = a["modules"][follower], a["modules"][leader]
        tol = config.robot_for(follower).tolerance
        fp = config.robot_for(follower)
        gap = math.dist(f["front_coupler"], lead["rear_coupler"])
        assert gap <= tol.position + fp.front_coupler * tol.heading + 1e-9
        ql = np.array([lead["final"][k] for k in ("x", "y", "psi", "phi")])
        dpsi = (f["final"]["psi"] - float(rear_heading(ql)) + math.pi) % (2 * math.pi) - math.pi
        assert abs(dpsi) <= tol.heading
        assert f["docked_to"] == leader and f["dock_time"] is not None
    assert {(d["follower"], d["leader"]) for d in a["docks"]} == set(
        zip(a["chain"][1:], a["chain"], strict=False))
    # same config, same seed: same summary
    assert comparable(a) == comparable(b)
    # every module's path as a table, one row per module per step, ending where the summary says
    import pyarrow.parquet as pq

    rows = pq.read_table(tmp_path / "a" / "trajectories.parquet").to_pylist()
    assert len(rows) == a["steps"] * 3
    for m in ("m1", "m2", "m3"):
        last = max((r for r in rows if r["module"] == m), key=lambda r: r["step"])
        assert last["step"] == a["steps"] - 1
        assert [last[k] for k in ("x", "y", "psi", "phi")] == pytest.approx(
            [a["modules"][m]["final"][k] for k in ("x", "y", "psi", "phi")], abs=1e-12)
    # the run folder
    run = json.loads((tmp_path / "a" / "run.json").read_text())
    roles = sorted((p["role"], p["module"] or "") for p in run["processes"])
    assert roles == [("coordinator", ""), ("module", "m1"), ("module", "m2"),
                     ("module", "m3"), ("recorder", "")]
    assert {m: r["pid"] for m, r in a["modules"].items()} == {
        p["module"]: p["pid"] for p in run["processes"] if p["role"] == "module"}
    for name in ("coordinator", "recorder", "m1", "m2", "m3"):
        assert (tmp_path / "a" / "logs" / f"{name}.log").stat().st_size > 0
    assert json.loads((tmp_path / "a" / "summary.json").read_text()) == a
    # where the CPU went: every process counted, each role's start-up and stepping
    cpu = a["cpu"]
    assert cpu["unknown"] == []
    for role in ("coordinator", "recorder", "modules", "launcher"):
        assert cpu["start_up"][role] > 0 and cpu["stepping"][role] > 0
    assert cpu["stepping_total"] == pytest.approx(sum(cpu["stepping"].values()), abs=0.01)
    assert cpu["modules_ms_per_step"] == pytest.approx(
        1000 * cpu["stepping"]["modules"] / a["steps"], rel=1e-3)
    assert {p["name"] for p in run["processes"] if p["cpu"] and p["cpu"] > 0} == {
        "coordinator", "recorder", "m1", "m2", "m3"}
    # the recording: valid, both timelines, the expected entities
    rec = Path(a["recording"])
    assert rrd_verify(rec).returncode == 0
    entities, timelines = rrd_contents(rec)
    assert {"sim_time", "step"} <= timelines
    for m in ("m1", "m2", "m3"):
        assert {f"/world/{m}/front", f"/world/{m}/rear", f"/world/{m}/beacons"} <= entities
    for m in a["chain"][1:]:
        assert {f"/world/{m}/target", f"/world/{m}/rays", f"/plots/{m}/e",
                f"/plots/{m}/theta1", f"/plots/{m}/resection_quality"} <= entities
    assert "/chain" in entities and "/events" in entities
    for pid in run_pids(tmp_path / "a") + run_pids(tmp_path / "b"):
        assert not pid_alive(pid)


def shipped_config(tmp_path: Path, name: str) -> tuple[Path, dict[str, Any]]:
    """A shipped config as users run it, only its swarm name and hub port made unique: its path
    in ``tmp_path`` and its contents."""
    cfg = yaml.safe_load((ROOT / "configs" / name).read_text())
    cfg["swarm"] = f"t{uuid.uuid4().hex[:10]}"
    cfg["zenoh"]["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    path = tmp_path / name
    path.write_text(yaml.safe_dump(cfg))
    return path, cfg


@pytest.mark.parametrize("shipped", ["3mod.yaml", "5mod.yaml"])
def test_shipped_configs_assemble_their_chains(tmp_path, swarm_run, shipped):
    """The shipped configs as users run them (only the swarm name and port made unique)."""
    path, cfg = shipped_config(tmp_path, shipped)
    code, summary, err = finish(swarm_run(path, tmp_path / "run"))
    assert code == 0, err
    assert summary["assembled"] and sorted(summary["chain"]) == sorted(
        m["id"] for m in cfg["modules"])
    assert len(summary["docks"]) == len(cfg["modules"]) - 1 and not summary["faults"]
    assert summary["collisions"] == [] and summary["clean"]  # measured: both clean today
    tol = cfg["robot"]["tolerance"]
    for dock in summary["docks"]:
        assert dock["position_error"] <= tol["position"]
        assert dock["heading_error_deg"] <= tol["heading_deg"]
    assert rrd_verify(Path(summary["recording"])).returncode == 0


def idle_in_the_way(tmp_path: Path, **over: Any) -> Path:
    """m2 drives from (-1.5, 0) to its target behind m1 at (-0.3, 0); m3, last in the chain and
    so idle until m2 has docked (sequential assembly), stands across that path at x = -0.8."""
    path = write_config(tmp_path)
    cfg = yaml.safe_load(path.read_text())
    cfg["modules"] = [
        {"id": "m1", "x": 0.0, "y": 0.0, "psi_deg": 0.0},
        {"id": "m2", "x": -1.5, "y": 0.0, "psi_deg": 0.0},
        {"id": "m3", "x": -0.8, "y": 0.1, "psi_deg": 90.0},
    ]
    cfg["assembly"] = {"head": "m1", "order": ["m1", "m2", "m3"], "strategy": "sequential"}
    # m3 stands in m2's line of sight too: with occlusion m2 would see only B (through m3's
    # joint gap), get no fix and never move; these tests are about contact, not the camera
    cfg["perception"]["occlusion"] = False
    cfg.update(over)
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_without_avoidance_driving_through_an_idle_module_is_a_collision(tmp_path, swarm_run):
    """Avoidance off: bodies pass through each other (no physics): one collision m2/m3,
    reported once, near where m3 stood (it sets off to make way, too late), and the run goes
    on to assemble — but not cleanly."""
    path = idle_in_the_way(tmp_path, avoidance={"enabled": False})
    code, summary, err = finish(swarm_run(path, tmp_path / "run"))
    assert code == 0, err
    assert summary["assembled"] and summary["chain"] == ["m1", "m2", "m3"]
    assert summary["clean"] is False
    (c,) = summary["collisions"]
    assert (c["a"], c["b"]) == ("m2", "m3")
    m2_dock = next(d["sim_time"] for d in summary["docks"] if d["follower"] == "m2")
    assert 0 < c["sim_time"] < m2_dock
    assert 0 < c["depth"] <= 0.3 * 0.05 + 1e-9  # at most one step's travel in
    assert -1.0 < c["where"][0] < -0.7 and abs(c["where"][1]) < 0.1, c  # where m3 stood
    assert "collision: m2 hits m3" in (tmp_path / "run" / "logs" / "coordinator.log").read_text()
    entities, _ = rrd_contents(Path(summary["recording"]))
    assert "/world/collisions" in entities


def test_sixteen_as_users_run_them_join_their_parts_from_the_back(tmp_path, swarm_run):
    """configs/16mod.yaml as users run it: four parts; the fourth docks to the third's tail
    while the third still waits on the line, and the third then docks towing both; the chain
    assembles without contact."""
    path, cfg = shipped_config(tmp_path, "16mod.yaml")
    code, summary, err = finish(swarm_run(path, tmp_path / "run"))
    assert code == 0, err
    assert summary["assembled"] and summary["clean"] is True and summary["collisions"] == []
    config = load_config(path)
    builder = ChainBuilder(config, summary["chain"])
    starts = [summary["chain"][j] for j in builder.part_starts()]
    assert len(starts) == 3  # four parts
    docked = {d["follower"]: d["sim_time"] for d in summary["docks"]}
    third, fourth = starts[1], starts[2]
    # the fourth part's first docked before the third's first did: to a waiting train
    assert docked[fourth] < docked[third]
    log = (tmp_path / "run" / "logs" / "coordinator.log").read_text()
    towing = [line for line in log.splitlines() if f"assigned: {third} docks to" in line]
    assert towing and all(m in towing[0] for m in builder.trailers(fourth) + [fourth])


def crossing_config(tmp_path: Path) -> Path:
    """Eight modules, parallel assembly, the chain's order given so that the straight paths of
    m2 (from the upper left to its slot behind the head) and m3 (from above the head to its
    staging pose below the chain's line) cross."""
    path = write_config(tmp_path, duration=300.0)
    cfg = yaml.safe_load(path.read_text())
    cfg["modules"] = [
        {"id": "m1", "x": 0.0, "y": 0.0, "psi_deg": 0.0},
        {"id": "m2", "x": -1.8, "y": 1.2, "psi_deg": -40.0},
        {"id": "m3", "x": -0.6, "y": 1.4, "psi_deg": -110.0},
        {"id": "m4", "x": -3.5, "y": 1.5, "psi_deg": 0.0},
        {"id": "m5", "x": -3.5, "y": -1.5, "psi_deg": 0.0},
        {"id": "m6", "x": -4.5, "y": 0.0, "psi_deg": 0.0},
        {"id": "m7", "x": -5.0, "y": 1.8, "psi_deg": 0.0},
        {"id": "m8", "x": -5.0, "y": -1.8, "psi_deg": 0.0},
    ]
    cfg["assembly"] = {"head": "m1", "order": [f"m{i}" for i in range(1, 9)],
                       "strategy": "parallel"}
    cfg["sim"]["step_timeout"] = 20.0
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_parallel_eight_with_a_crossing_assemble_without_contact(tmp_path, swarm_run):
    path = crossing_config(tmp_path)
    code, summary, err = finish(swarm_run(path, tmp_path / "run"))
    assert code == 0, err
    assert summary["assembled"] and summary["chain"] == [f"m{i}" for i in range(1, 9)]
    assert summary["collisions"] == [] and summary["clean"] is True
    import pyarrow.parquet as pq

    rows = pq.read_table(tmp_path / "run" / "trajectories.parquet").to_pylist()
    # everyone moves at once: at some step all seven followers are on their way together
    moving: dict[int, int] = {}
    for r in rows:
        if r["phase"] in ("staging", "docking"):
            moving[r["step"]] = moving.get(r["step"], 0) + 1
    assert max(moving.values()) == 7
    # the crossing is real: m2's straight path (start to its slot) and m3's (start to its
    # staging pose, from the plan) cross
    config = load_config(path)
    builder = ChainBuilder(config, config.assembly.order)
    slot2 = builder.slots["m2"]
    stage3 = builder.staging["m3"]
    start = {m.id: (m.x, m.y) for m in config.modules}
    assert segments_cross(start["m2"], slot2[:2], start["m3"], stage3[:2])


def test_eight_in_two_parts_build_the_second_behind_its_first_then_tow_it_in(tmp_path,
                                                                              swarm_run):
    """The crossing's eight in two parts: m1 ← … ← m5 from the head, m6 ← m7 ← m8 at the same
    time behind m6 waiting on the chain's line; then m6 docks to m5 towing m7 and m8."""
    path = crossing_config(tmp_path)
    cfg = yaml.safe_load(path.read_text())
    cfg["assembly"]["parts"] = 2
    path.write_text(yaml.safe_dump(cfg))
    code, summary, err = finish(swarm_run(path, tmp_path / "run"))
    assert code == 0, err
    assert summary["assembled"] and summary["chain"] == [f"m{i}" for i in range(1, 9)]
    assert summary["collisions"] == [] and summary["clean"] is True
    docked = {d["follower"]: d["sim_time"] for d in summary["docks"]}
    # the second part was built before its first module docked, towing it
    assert docked["m7"] < docked["m6"] and docked["m8"] < docked["m6"]
    assert docked["m5"] < docked["m6"]
    log = (tmp_path / "run" / "logs" / "coordinator.log").read_text()
    assert "m6 docks to m5, towing m7, m8" in log
    # towed, they moved with it: m8's P travelled about part_gap between the two docks
    import pyarrow.parquet as pq

    rows = [r for r in pq.read_table(tmp_path / "run" / "trajectories.parquet").to_pylist()
            if r["module"] == "m8"]
    at = {round(r["sim_time"], 2): (r["x"], r["y"]) for r in rows}
    before, after = at[round(docked["m8"], 2)], at[round(docked["m6"], 2)]
    gap = SwarmConfig.model_validate(cfg).assembly.part_gap
    assert math.dist(before, after) == pytest.approx(gap, abs=0.1)


def segments_cross(a0: Any, a1: Any, b0: Any, b1: Any) -> bool:
    """Whether the segments a0–a1 and b0–b1 (2-D points) cross."""
    def side(p: Any, q: Any, r: Any) -> float:
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    return (side(a0, a1, b0) * side(a0, a1, b1) < 0) and (side(b0, b1, a0) * side(b0, b1, a1) < 0)


def wait_started(run_dir: Path, timeout: float = 60.0) -> None:
    """Until the coordinator has planned the chain (everyone joined, ticks running)."""
    log = run_dir / "logs" / "coordinator.log"
    wait_for(lambda: log.exists() and "chain plan" in log.read_text(), timeout,
             "the swarm to start")


def test_sigkilled_module_not_restarted_is_lost_and_planned_around(tmp_path, swarm_run):
    cfg = write_config(tmp_path)
    data = yaml.safe_load(cfg.read_text())
    data["supervision"] = {"restart": "never"}
    cfg.write_text(yaml.safe_dump(data))
    out = tmp_path / "run"
    p = swarm_run(cfg, out, "--realtime", "1")
    wait_started(out)
    run = json.loads((out / "run.json").read_text())
    victim = next(x["pid"] for x in run["processes"] if x["module"] == "m3")
    os.kill(victim, signal.SIGKILL)
    code, summary, err = finish(p)
    assert code == (0 if summary["assembled"] else 1), err
    assert not summary["full_chain"] and summary["lost"] == ["m3"]
    assert {"module": "m3", "kind": "left"} in [
        {"module": f["module"], "kind": f["kind"]} for f in summary["faults"]]
    assert summary["restarts"] == {}
    run = json.loads((out / "run.json").read_text())
    assert [x["name"] for x in run["processes"]].count("m3") == 1  # never restarted
    for pid in run_pids(out):
        assert not pid_alive(pid)
    assert rrd_verify(Path(summary["recording"])).returncode == 0


def test_sigint_stops_everything_and_keeps_the_recording(tmp_path, swarm_run):
    cfg = write_config(tmp_path)
    out = tmp_path / "run"
    p = swarm_run(cfg, out, "--realtime", "1")
    wait_started(out)
    pids = run_pids(out)
    assert len(pids) == 5 and all(pid_alive(x) for x in pids)
    p.send_signal(signal.SIGINT)
    code, summary, _ = finish(p)
    assert code == 130
    assert not summary["assembled"]
    for pid in pids:
        assert not pid_alive(pid), f"process {pid} left behind"
    check = rrd_verify(out / "recording.rrd")
    assert check.returncode == 0, check.stderr
    _, timelines = rrd_contents(out / "recording.rrd")
    assert "sim_time" in timelines


def test_garbled_messages_are_dropped_not_fatal(tmp_path, swarm_run):
    from artpark_protocol.keys import KeySpace
    from artpark_protocol.transport import open_session

    cfg_path = write_config(tmp_path)
    config = load_config(cfg_path)
    out = tmp_path / "run"
    p = swarm_run(cfg_path, out, "--realtime", "4")
    wait_started(out)
    sw = config.swarm
    keys = KeySpace(sw)
    # garbage where module m2 may publish (its own keys), with m2's own credentials
    junk = [
        (keys.state("m2"), b"\x00\xffnot json"),
        (keys.state("m2"), b'{"swarm": "%s", "module": "m2"}' % sw.encode()),
        (keys.state("m2"), b"[1, 2, 3]"),
        (keys.telemetry("m2"), b'{"swarm": "other", "module": "m2"}'),
        (keys.module_event("m2"), b"{}"),
    ]
    as_m2 = config.zenoh.model_copy(update={"credentials": out / "secrets" / "m2.cred"})
    with open_session(as_m2) as s:
        for key, payload in junk * 3:
            s.put(key, payload)
    code, summary, err = finish(p)
    assert code == 0, err
    assert summary["assembled"]
    logs = {n: (out / "logs" / f"{n}.log").read_text() for n in ("coordinator", "recorder")}
    assert "dropped message" in logs["coordinator"]
    assert "dropped message" in logs["recorder"]
    assert json.loads((out / "run.json").read_text())["finished"]["dropped"] > 0


def test_a_module_started_by_hand_joins_the_swarm(tmp_path, swarm_run):
    cfg = write_config(tmp_path, external=("m2",))
    config = load_config(cfg)
    out = tmp_path / "run"
    p = swarm_run(cfg, out)
    wait_for(lambda: (out / "run.json").exists(), 60, "run.json")
    run = json.loads((out / "run.json").read_text())
    assert "m2" not in [x["module"] for x in run["processes"]]
    joiner = subprocess.Popen(cli("module", str(cfg), "--id", "m2", "--connect",
                                  config.zenoh.listen[0], "--credentials",
                                  str(out / "secrets" / "m2.cred")),
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        code, summary, err = finish(p)
        assert code == 0, err
        assert summary["assembled"] and summary["modules"]["m2"]["pid"] is None
        assert summary["modules"]["m2"]["docked_to"] is not None
        assert joiner.wait(timeout=30) == 0
    finally:
        if joiner.poll() is None:
            joiner.kill()
            joiner.wait()


BAD_CONFIGS: list[tuple[str, str | None, str]] = [
    ("not_yaml", "swarm: [unclosed\n  modules: {", "not YAML"),
    ("unknown_key", "swarm: s\nmodules: [{id: m1, x: 0, y: 0}]\nwarp: 9\n", "warp: unknown key"),
    ("bad_value", "swarm: s\nmodules: [{id: m1, x: 0, y: 0}, {id: m2, x: fast, y: 0}]\n",
     "modules.1.x"),
    ("duplicate_id", "swarm: s\nmodules: [{id: m1, x: 0, y: 0}, {id: m1, x: 1, y: 0}]\n",
     "duplicate module id"),
    ("missing_file", None, "no such file"),
]


@pytest.mark.parametrize("command", ["up", "validate"])
@pytest.mark.parametrize(("name", "text", "needle"), BAD_CONFIGS, ids=[b[0] for b in BAD_CONFIGS])
def test_bad_config_exits_2_with_one_line(tmp_path, command, name, text, needle):
    path = tmp_path / f"{name}.yaml"
    if text is not None:
        path.write_text(text)
    r = subprocess.run(cli(command, str(path), *(["--out", str(tmp_path / "o")]
                                                  if command == "up" else [])),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert str(path) in lines[0] and needle in lines[0]
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()  # nothing started


def test_validate_and_schema_on_shipped_configs():
    root = Path(__file__).resolve().parents[1]
    for cfg in ("configs/3mod.yaml", "configs/5mod.yaml"):
        r = subprocess.run(cli("validate", str(root / cfg)), capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 0, r.stderr
        assert r.stdout.startswith("OK ") and len(r.stdout.strip().splitlines()) == 1
    r = subprocess.run(cli("schema"), capture_output=True, text=True, timeout=60)
    schema = json.loads(r.stdout)
    assert "modules" in schema["properties"] and schema["additionalProperties"] is False


def test_a_busy_hub_port_is_refused_before_anything_starts(tmp_path):
    cfg = write_config(tmp_path)
    endpoint = load_config(cfg).zenoh.listen[0]
    port = int(endpoint.rsplit(":", 1)[1])
    with socket.socket() as other:
        other.bind(("127.0.0.1", port))
        other.listen()
        r = subprocess.run(cli("up", str(cfg), "--out", str(tmp_path / "o")),
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and endpoint in r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("extra", [["--out", "{file}"], ["--connect", "http://127.0.0.1:9/"]])
def test_bad_up_options_exit_2_before_anything_starts(tmp_path, extra):
    cfg = write_config(tmp_path)
    a_file = tmp_path / "a-file"
    a_file.write_text("not a folder")
    args = [x.format(file=a_file) for x in extra]
    r = subprocess.run(cli("up", str(cfg), *args), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not (Path("runs").exists() and any(Path("runs").glob(f"{load_config(cfg).swarm}-*")))


def test_well_formed_hostile_messages_are_dropped_and_change_nothing(tmp_path, swarm_run):
    """With modules' own credentials, messages that decode fine but make no sense: on the keys a
    module may publish, every process drops them (logged once per kind); on the others the hub
    drops them (the access control); and the run is the undisturbed run of the same config."""
    import zenoh

    from artpark_protocol.keys import KeySpace
    from artpark_protocol.messages import Assignment, ModuleState, Tick, encode
    from artpark_protocol.transport import open_session

    cfg_path, twin = write_config(tmp_path), write_config(tmp_path)
    config = load_config(cfg_path)
    undisturbed = swarm_run(twin, tmp_path / "undisturbed")
    out = tmp_path / "run"
    p = swarm_run(cfg_path, out, "--realtime", "4")
    wait_started(out)
    sw, period = config.swarm, config.sim.control_period
    keys = KeySpace(sw)

    def h(sender: str, step: int) -> dict[str, Any]:
        return {"swarm": sw, "module": sender, "step": step, "sim_time": step * period}

    def as_member(m: str):  # noqa: ANN202
        return open_session(config.zenoh.model_copy(
            update={"credentials": out / "secrets" / f"{m}.cred"}))

    with as_member("m1") as s, as_member("m2") as s2:
        clock = s.declare_subscriber(keys.clock, zenoh.handlers.RingChannel(16))
        seen: list[int] = []

        def ticking() -> bool:
            while (smp := clock.try_recv()) is not None:
                seen.append(json.loads(smp.payload.to_bytes())["step"])
            return bool(seen) and max(seen) >= 3  # the followers have their assignments

        wait_for(ticking, 30, "the swarm's ticks")
        k = max(seen)
        m1_state = {**h("m1", k), "phase": "holding"}
        hostile = [
            (keys.assign("m3"), encode(Assignment(**h("coordinator", k), to="m3", task="dock",
                                                  leader="zzz"))),
            (keys.assign("m2"), encode(Assignment(**h("coordinator", k), to="m2", task="dock",
                                                  leader="m2"))),
            (keys.clock, encode(Tick(**h("coordinator", 10**9)))),
            (keys.state("m1"), json.dumps({**m1_state, **h("m1", 2**63), "sim_time": 0.0,
                                           "q": [0, 0, 0, 0]})),
            (keys.state("m1"), json.dumps({**m1_state, "q": [float("nan"), 0, 0, 0]})),
            (keys.state("m1"), json.dumps({**m1_state, "q": [1e308, -1e308, 0, 0]})),
            # m2 "docked" where it cannot be yet, for the step being decided
            (keys.state("m2"), encode(ModuleState(**h("m2", k + 1), q=[-0.35, 0.0, 0.0, 0.0],
                                                  phase="docked", leader="m1",
                                                  docked_to="m1"))),
        ]
        for key, payload in hostile * 3:  # m2's own key with m2's credentials, the rest as m1
            (s2 if key == keys.state("m2") else s).put(key, payload)
    code, summary, err = finish(p)
    ref_code, ref, _ = finish(undisturbed)
    assert ref_code == 0 and ref["assembled"]
    # the honest path drops nothing: every rule holds for every honest message
    ref_finished = json.loads((tmp_path / "undisturbed" / "run.json").read_text())["finished"]
    assert ref_finished["dropped"] == 0 and ref_finished["launcher_dropped"] == {}
    for log in (tmp_path / "undisturbed" / "logs").glob("*.log"):
        assert "dropped message" not in log.read_text(), log.name
    assert code == 0, err
    assert summary["assembled"] and not summary["faults"]
    assert summary["chain"] == ref["chain"] and summary["steps"] == ref["steps"]
    assert [(d["follower"], d["leader"]) for d in summary["docks"]] == [
        (d["follower"], d["leader"]) for d in ref["docks"]]
    check = rrd_verify(Path(summary["recording"]))
    assert check.returncode == 0, check.stderr
    logs = {n: (out / "logs" / f"{n}.log").read_text()
            for n in ("coordinator", "recorder", "m1", "m2", "m3")}
    assert not any("Traceback" in text for text in logs.values())
    # the assignments and the tick came from a module's credentials: the hub dropped them
    assert "[unknown_id]" not in logs["m3"] and "[self_reference]" not in logs["m2"]
    assert "[unknown_id]" not in logs["recorder"]
    for kind in ("[step_range]", "[non_finite]", "[out_of_world]"):  # m1's absurd states
        assert logs["coordinator"].count(kind) == 1 and kind in logs["recorder"]
    finished = json.loads((out / "run.json").read_text())["finished"]
    assert finished["dropped"] > 0 and finished["launcher_dropped"]
    for pid in run_pids(out) + run_pids(tmp_path / "undisturbed"):
        assert not pid_alive(pid)


def test_a_follower_in_front_of_the_head_is_routed_round_the_chain(tmp_path, swarm_run):
    """m4 starts in front of the head, its staging pose behind the chain's third slot: its
    straight way there runs along the chain's line, where m2 and m3 dock. It is sent round
    by way of via-points beside the line, and the chain assembles clean; between the head and
    m3's slot m4's P keeps 0.8 m from the line. Measured: 1.00 m, assembled in 28.7 s; before
    routing m4 reversed past the head 0.42 m from the line, in m3's way (m3 docked at 34.0 s
    instead of 16.75 s), 38.45 s."""
    path = write_config(tmp_path, duration=200.0, step_timeout=20.0)
    cfg = yaml.safe_load(path.read_text())
    cfg["modules"] = [
        {"id": "m1", "x": 0.0, "y": 0.0, "psi_deg": 0.0},
        {"id": "m2", "x": -1.0, "y": 1.0, "psi_deg": 0.0},
        {"id": "m3", "x": -1.5, "y": -1.2, "psi_deg": 0.0},
        {"id": "m4", "x": 1.2, "y": 0.2, "psi_deg": 90.0},
    ]
    cfg["assembly"] = {"head": "m1", "order": ["m1", "m2", "m3", "m4"], "strategy": "parallel"}
    path.write_text(yaml.safe_dump(cfg))
    code, summary, err = finish(swarm_run(path, tmp_path / "run"))
    assert code == 0, err
    assert summary["assembled"] and summary["chain"] == ["m1", "m2", "m3", "m4"]
    assert summary["collisions"] == [] and summary["clean"] is True
    log = (tmp_path / "run" / "logs" / "coordinator.log").read_text()
    assert "m4 stages" in log and "round the chain's line" in log
    import pyarrow.parquet as pq

    config = load_config(path)
    slot3 = ChainBuilder(config, config.assembly.order).slots["m3"]
    rows = [r for r in pq.read_table(tmp_path / "run" / "trajectories.parquet").to_pylist()
            if r["module"] == "m4"]
    between = [r for r in rows if slot3[0] + 0.15 <= r["x"] <= -0.2]
    assert between and min(abs(r["y"]) for r in between) > 0.8
