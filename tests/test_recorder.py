"""RerunLog against real payloads, read back with Rerun's own reader and CLI (no mocks)."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pydantic import BaseModel
from rerun.chunk import RrdReader

from artpark_core import kinematics as kin
from artpark_core import positioning as pos
from artpark_core.plant import Plant
from artpark_core.robot import RobotParams
from artpark_core.sensing import bearings
from artpark_protocol.config import SwarmConfig
from artpark_protocol.messages import (
    Assignment,
    Chain,
    Event,
    ModuleState,
    RobotView,
    Telemetry,
    Tick,
    TruthView,
)
from recorder.blueprint import SIGNALS
from recorder.geometry import Trail, drawings
from recorder.rerun_log import RerunLog, format_event, stampable
from recorder.viewer import port_open, rerun_executable, viewer_command

SWARM = "vizt"
PERIOD = 0.05
STEPS = 12


def make_config() -> SwarmConfig:
    return SwarmConfig.model_validate({
        "swarm": SWARM,
        "controller": {"name": "paper"},
        "perception": {"feedback": "beacons"},
        "modules": [
            {"id": "m1", "x": 0.0, "y": 0.0, "psi_deg": 0.0},
            {"id": "m2", "x": -0.8, "y": 0.4, "psi_deg": -20.0},
            {"id": "m3", "x": -0.6, "y": -0.5, "psi_deg": 30.0, "phi_deg": 10.0},
        ],
    })


def script(config: SwarmConfig) -> Iterator[BaseModel]:
    """A few steps of a run: m1 holds as head, m2 and m3 drive towards their leaders' targets
    (real plants, real bearings and resection), with the coordinator's events and chain."""
    plants = {m.id: Plant(config.robot_for(m.id), np.array(m.q0())) for m in config.modules}
    leader = {"m2": "m1", "m3": "m2"}

    def h(sender: str, step: int) -> dict[str, object]:
        return {"swarm": SWARM, "module": sender, "step": step, "sim_time": step * PERIOD}

    for m in plants:
        yield Event(**h("coordinator", 0), kind="joined", text=f"{m} joined")
    yield Chain(**h("coordinator", 0), head="m1", order=["m1", "m2", "m3"])
    for f, ld in leader.items():
        yield Assignment(**h("coordinator", 0), to=f, task="dock", leader=ld)
        yield Event(**h("coordinator", 0), kind="assigned", text=f"{f} docks to {ld}",
                    data={"follower": f, "leader": ld})
    for step in range(STEPS):
        yield Tick(**h("coordinator", step))
        for m, plant in plants.items():
            if m in leader:
                plant.step(np.array([0.1, 0.05]), PERIOD)
            p = config.robot_for(m)
            phase = "holding" if m == "m1" else "docking"
            yield ModuleState(**h(m, step), q=list(plant.q), phase=phase, leader=leader.get(m))
            if m not in leader:
                continue
            lp = config.robot_for(leader[m])
            frame = kin.docking_target(plants[leader[m]].q, lp, p)
            s = kin.state_in_frame(plant.q, frame)
            polar = kin.to_polar(s)
            beacons = kin.beacons_in_target(lp, p)
            b = bearings(s[:3], beacons)
            est, quality = pos.resect(b, beacons)
            yield Telemetry(
                **h(m, step),
                truth=TruthView(target_frame=list(frame), e=polar[0], theta1=polar[1],
                                theta2=polar[2], phi=polar[3]),
                robot=RobotView(estimate=[*est, s[3]], v=0.1, omega=0.05,
                                progress=0.5 * polar[0] ** 2, resection_quality=float(quality),
                                position_std=0.01, bearings=list(b), controller="paper"))
    yield Chain(**h("coordinator", STEPS), head="m1", links=[("m2", "m1")],
                order=["m1", "m2", "m3"])
    for k, where in ((3, [-0.5, 0.2]), (5, [-0.7, 0.1])):
        yield Event(**h("coordinator", k), kind="collision", text="m2 hits m3",
                    data={"a": "m2", "b": "m3", "sim_time": k * PERIOD, "depth": 0.01,
                          "where": where})
    yield Event(**h("coordinator", STEPS), kind="docked", text="m2 docked to m1",
                data={"follower": "m2", "leader": "m1", "position_error": 0.003})
    yield Event(**h("m3", STEPS), kind="dropped", text="1 garbled message")
    yield Event(**h("coordinator", STEPS), kind="done", text="chain assembled")


def entity_timelines(path: Path) -> dict[str, set[str]]:
    """Entity path → timelines seen on its temporal chunks (empty set: static only)."""
    out: dict[str, set[str]] = defaultdict(set)
    for chunk in RrdReader(path).stream():
        out[chunk.entity_path].update(chunk.timeline_names)
    return dict(out)


def column(path: Path, entity: str, name: str) -> list[object]:
    """Every value of one column of one entity, in file order."""
    values: list[object] = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            values += chunk.to_record_batch().column(name).to_pylist()
    return values


def verify(path: Path) -> None:
    r = subprocess.run([rerun_executable(), "rrd", "verify", str(path)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, RerunLog]:
    config = make_config()
    path = tmp_path_factory.mktemp("recorder") / "recording.rrd"
    log = RerunLog(config, path)
    for msg in script(config):
        log.on_message(msg)
    log.close()
    return path, log


def test_recording_is_valid_with_footer(recording: tuple[Path, RerunLog]) -> None:
    path, _ = recording
    verify(path)
    RrdReader(path).store()  # raises for a file without footer/manifest


def test_expected_entities_on_both_timelines(recording: tuple[Path, RerunLog]) -> None:
    path, _ = recording
    ents = entity_timelines(path)
    expected = ["/events", "/events/m3", "/events/assign", "/chain", "/world/collisions"]
    for m in ("m1", "m2", "m3"):
        expected += [f"/world/{m}/{part}" for part in
                     ("front", "rear", "joint", "couplers", "beacons")]
    for m in ("m2", "m3"):
        expected += [f"/world/{m}/{part}" for part in ("trail/0", "target", "rays", "estimate")]
        expected += [f"/plots/{m}/{sig}" for sig, _ in SIGNALS]
    missing = [e for e in expected if e not in ents]
    assert not missing, f"missing entities: {missing}"
    for e in expected:
        assert ents[e] == {"sim_time", "step"}, (e, ents[e])
    # static: the config and the y-up transform; m1 never sends telemetry, so no plot data
    assert "/config" in ents and "/world" in ents
    assert all(not ents.get(f"/plots/m1/{sig}") for sig, _ in SIGNALS)


def test_stamps_come_from_the_payload_header(recording: tuple[Path, RerunLog]) -> None:
    path, log = recording
    steps = column(path, "/plots/m2/e", "step")
    times = column(path, "/plots/m2/e", "sim_time")
    assert sorted(steps) == list(range(STEPS))
    by_step = dict(zip(steps, times, strict=True))
    for k, t in by_step.items():
        assert abs(t.total_seconds() - k * PERIOD) < 1e-6
    assert log.counts["Telemetry"] == 2 * STEPS
    assert log.counts["ModuleState"] == 3 * STEPS


def test_collisions_accumulate_as_points(recording: tuple[Path, RerunLog]) -> None:
    path, _ = recording
    pos = column(path, "/world/collisions", "Points2D:positions")
    assert [len(p) for p in pos] == [1, 2]
    np.testing.assert_allclose(np.asarray(pos[1]), [[-0.5, 0.2], [-0.7, 0.1]], atol=1e-6)
    assert column(path, "/world/collisions", "step") == [3, 5]


def test_trail_accumulates_and_parked_module_is_drawn_once(
    recording: tuple[Path, RerunLog],
) -> None:
    path, _ = recording
    strips = column(path, "/world/m2/trail/0", "LineStrips2D:strips")
    lengths = [len(s[0]) for s in strips]
    assert lengths == sorted(lengths) and lengths[-1] > 2
    # m1 holds still: its outline is logged once, not every step
    assert len(column(path, "/world/m1/front", "LineStrips2D:strips")) == 1


def test_tolerant_of_unknown_foreign_nan_and_double_close(tmp_path: Path) -> None:
    config = make_config()
    path = tmp_path / "odd.rrd"
    log = RerunLog(config, path)

    class Stranger(BaseModel):
        step: int = 0

    h = {"swarm": SWARM, "module": "m2", "step": 1, "sim_time": PERIOD}
    log.on_message(Stranger())
    log.on_message(ModuleState(**{**h, "swarm": "other"}, q=[0, 0, 0, 0], phase="idle"))
    log.on_message(ModuleState(**h, q=[math.nan, 0, 0, 0], phase="idle"))
    log.on_message(ModuleState(**{**h, "module": "m2"}, q=[-0.5, 0.2, 0.1, 0.0],
                                    phase="docking", leader="m1"))
    log.on_message(Telemetry(**h, truth=TruthView(target_frame=[-0.3, 0, 0]),
                             robot=RobotView(estimate=[math.nan] * 4,
                                             bearings=[math.nan, 0.1, math.nan])))
    log.on_message(Telemetry(**h))  # every float NaN, no frame, no bearings
    log.on_message(Telemetry(**{**h, "module": "zz"}, truth=TruthView(e=1.0)))  # not in the config
    log.on_message(Event(**{**h, "module": "coordinator"}, kind="fault", data={"m": "m3"}))
    log.close()
    log.close()
    log.on_message(Tick(**h))
    assert log.counts["ignored"] == 1
    assert log.counts["foreign"] == 1
    assert log.counts["nan_state"] == 1
    assert log.counts["nan_scalar"] > 0
    assert log.counts["after_close"] == 1
    verify(path)
    ents = entity_timelines(path)
    assert "/world/m2/rays" in ents and "/plots/zz/e" in ents
    assert not ents["/world/m2/estimate"]  # only its static style: a NaN estimate is not drawn


def test_a_time_past_rerun_timelines_is_skipped_not_an_overflow(tmp_path: Path) -> None:
    """Step 2^63 once raised OverflowError inside rerun; the recorder process's checks stop it
    long before, and RerunLog itself refuses what a 64-bit timeline cannot hold."""
    path = tmp_path / "big.rrd"
    log = RerunLog(make_config(), path)
    h = {"swarm": SWARM, "module": "m2", "step": 1, "sim_time": PERIOD}
    for odd in ({"step": 2**63}, {"step": 2**70}, {"sim_time": 1e300}, {"sim_time": 1e10}):
        assert not stampable(Tick(**{**h, "module": "coordinator", **odd}))
        log.on_message(ModuleState(**{**h, **odd}, q=[-0.5, 0.2, 0.1, 0.0], phase="idle"))
    assert stampable(Tick(**{**h, "module": "coordinator", "step": 2**63 - 1, "sim_time": 9e9}))
    log.on_message(ModuleState(**h, q=[-0.5, 0.2, 0.1, 0.0], phase="idle"))
    log.close()
    assert log.counts["unstampable"] == 4 and log.counts["ModuleState"] == 1
    verify(path)


def test_bad_connect_url_names_the_option(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="--connect"):
        RerunLog(make_config(), tmp_path / "r.rrd", connect="http://127.0.0.1:9876")
    with pytest.raises(ValueError, match="--spawn"):
        RerunLog(make_config(), tmp_path / "r.rrd", spawn=True,
                 connect="rerun+http://127.0.0.1:9876/proxy")


def test_trail_comes_in_pieces_that_join_and_together_are_the_path() -> None:
    trail = Trail(spacing=0.01, piece=10)
    assert trail.add(0.0, 0.0) and not trail.add(0.005, 0.0)  # too close: not added
    for i in range(1, 100):
        trail.add(0.02 * i, 0.0)
    pieces = trail.take_done()
    assert [k for k, _ in pieces] == list(range(len(pieces))) and trail.index == len(pieces)
    assert all(len(p) == 10 for _, p in pieces) and 2 <= len(trail.points) <= 10
    for (_, a), (_, b) in zip(pieces, [*pieces[1:], (0, trail.points)], strict=True):
        assert tuple(b[0]) == tuple(a[-1])  # each piece starts where the last one ended
    path = np.concatenate([pieces[0][1]] + [p[1:] for _, p in pieces[1:]] + [trail.points[1:]])
    assert np.allclose(path[:, 0], 0.02 * np.arange(100)) and not trail.take_done()
    with pytest.raises(ValueError, match="at least 2 points"):
        Trail(piece=1)


def test_event_lines_do_not_repeat_sender_or_kind() -> None:
    h = {"swarm": SWARM, "step": 0, "sim_time": 0.0}
    assert format_event(Event(**h, module="coordinator", kind="done", text="done: assembled")) \
        == "done: assembled"
    assert format_event(Event(**h, module="m1", kind="stopped", text="m1 stopped (done)")) \
        == "m1 stopped (done)"
    assert format_event(Event(**h, module="m2", kind="fault", text="lost beacons")) \
        == "m2 fault: lost beacons"
    assert format_event(Event(**h, module="coordinator", kind="left", data={"module": "m3"})) \
        == 'left: {"module": "m3"}'


def test_spawned_viewer_binds_loopback_only() -> None:
    # rr.spawn() cannot pass --bind and its viewer listens on every interface; ours must not
    cmd = viewer_command(9876)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    assert cmd[cmd.index("--port") + 1] == "9876"
    assert Path(cmd[0]).is_file()


# ---------------------------------------------------------------------------------------------
# streaming to a running server (the --connect path, and --spawn finding a viewer already there)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def grpc_server(tmp_path: Path) -> Iterator[tuple[int, Path]]:
    """``rerun --serve-grpc`` on 127.0.0.1 saving what it receives; stopped by its pid."""
    port, saved = free_port(), tmp_path / "received.rrd"
    proc = subprocess.Popen(
        [rerun_executable(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port),
         "--save", str(saved)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "CI": "1"})
    try:
        deadline = time.monotonic() + 20
        while not port_open(port):
            assert proc.poll() is None, "rerun server exited"
            assert time.monotonic() < deadline, "rerun server not listening"
            time.sleep(0.05)
        yield port, saved
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def received_entities(saved: Path, deadline_s: float = 20.0) -> set[str]:
    """Entities in the server's file, once it holds the world (polled with a deadline)."""
    deadline = time.monotonic() + deadline_s
    while True:
        ents: set[str] = set()
        if saved.exists() and saved.stat().st_size > 0:
            try:
                ents = set(entity_timelines(saved))
            except Exception:  # noqa: BLE001 - a file still being written may end mid-chunk
                ents = set()
        if "/world/m2/front" in ents or time.monotonic() > deadline:
            return ents
        time.sleep(0.1)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the server's own --save file
@pytest.mark.parametrize("mode", ["connect", "spawn-finds-viewer"])
def test_streams_to_a_running_server(
    tmp_path: Path, grpc_server: tuple[int, Path], mode: str
) -> None:
    port, saved = grpc_server
    config = make_config()
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    if mode == "connect":
        log = RerunLog(config, tmp_path / "own.rrd", connect=url)
    else:
        log = RerunLog(config, tmp_path / "own.rrd", spawn=True, viewer_port=port)
        assert log.viewer is None  # a server already listens there: nothing spawned
    for msg in script(config):
        log.on_message(msg)
    log.close()
    verify(tmp_path / "own.rrd")
    ents = received_entities(saved)
    assert {"/world/m2/front", "/plots/m2/e", "/events", "/chain"} <= ents


def test_the_trajectory_table_has_a_row_per_module_per_step(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    from recorder.trajectories import COLUMNS, TrajectoryTable

    config = make_config()
    table = TrajectoryTable()
    msgs = list(script(config))
    for msg in msgs:
        table.add(msg)
    table.write(tmp_path / "t.parquet")
    t = pq.read_table(tmp_path / "t.parquet")
    assert t.column_names == list(COLUMNS)
    assert t.num_rows == STEPS * len(config.modules)
    rows = t.to_pylist()
    assert [(r["step"], r["module"]) for r in rows] == sorted(
        (r["step"], r["module"]) for r in rows)
    states = {(m.module, m.step): m for m in msgs if isinstance(m, ModuleState)}
    for r in rows:
        s = states[(r["module"], r["step"])]
        assert [r["x"], r["y"], r["psi"], r["phi"]] == list(s.q)
        assert r["phase"] == s.phase and r["leader"] == s.leader
        if r["module"] == "m1":  # the head sends no telemetry: no command
            assert math.isnan(r["v"]) and math.isnan(r["omega"])
        else:
            assert (r["v"], r["omega"]) == (0.1, 0.05)


def test_a_modules_drawings_at_many_states_are_its_geometry_at_each() -> None:
    params = RobotParams()
    rng = np.random.default_rng(3)
    qs = np.column_stack([rng.uniform(-5, 5, (7, 2)), rng.uniform(-np.pi, np.pi, 7),
                          rng.uniform(-1, 1, 7)])
    d = drawings(qs, params)
    assert d.front.shape == d.rear.shape == (7, 5, 2) and d.couplers.shape == (7, 2, 2, 2)
    for i, q in enumerate(qs):
        front, rear = kin.outlines(q, params)
        assert np.allclose(d.front[i], np.vstack([front, front[:1]]), atol=1e-12)
        assert np.allclose(d.rear[i], np.vstack([rear, rear[:1]]), atol=1e-12)
        assert np.allclose(d.joint[i], kin.joint(q, params), atol=1e-12)
        assert np.allclose(d.couplers[i, 0], [q[:2], kin.front_coupler(q, params)], atol=1e-12)
        assert np.allclose(d.couplers[i, 1], [kin.rear_frame(q, params)[:2],
                                              kin.rear_coupler(q, params)], atol=1e-12)
        assert np.allclose(d.beacons[i], kin.beacons_world(q, params), atol=1e-12)
    one = drawings(qs[2], params)
    assert all(np.allclose(a[0], b[2]) for a, b in zip(one, d, strict=True))


def test_queued_rows_are_stored_one_row_per_step_cleared_rows_empty(tmp_path: Path) -> None:
    import rerun as rr

    from recorder.columns import Rows, TimeIndex

    path = tmp_path / "rows.rrd"
    stream = rr.RecordingStream("rows-test", recording_id="rows")
    stream.set_sinks(rr.FileSink(path))
    strips = Rows(rr.LineStrips2D, ("strips",))
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 0]], dtype=float)
    strips.add(3, 0.15, strips=square[None])
    strips.add(4, 0.20, strips=np.empty((0, 2)))  # cleared
    strips.add(5, 0.25, strips=np.stack([square, 2 * square]))
    arrows = Rows(rr.Arrows2D, ("origins", "vectors"))
    arrows.add(3, 0.15, origins=np.zeros((1, 2)), vectors=np.ones((1, 2)))
    with pytest.raises(ValueError, match="vectors: 2 instances"):
        arrows.add(4, 0.20, origins=np.zeros((1, 2)), vectors=np.ones((2, 2)))
    index = TimeIndex()
    strips.send(stream, "a", index)
    arrows.send(stream, "b", index)
    assert len(strips) == 0 and len(arrows) == 0
    stream.flush(timeout_sec=10.0)
    stream.disconnect()
    assert column(path, "/a", "step") == [3, 4, 5]
    rows = column(path, "/a", "LineStrips2D:strips")
    assert [len(r or []) for r in rows] == [1, 0, 2]
    assert np.allclose(rows[2][1], 2 * square)
    assert column(path, "/b", "step") == [3]


# ---------------------------------------------------------------------------------------------
# the scenario's phases: the event log, one bar per phase, the chain as links open, the table


def scenario_config() -> SwarmConfig:
    """:func:`make_config` started as one chain, with a scenario of two phases."""
    raw = make_config().model_dump(mode="json", exclude_unset=True)
    return SwarmConfig.model_validate({
        **raw, "start": {"chain": ["m1", "m2", "m3"], "head_pose": {"x": 0, "y": 0}},
        "scenario": [{"split": {"at": "all"}}, {"hold": {"time": 0.15}}]})


def phase_event(step: int, index: int, kind: str, ok: bool | None = None,
                sender: str = "coordinator") -> Event:
    n, t = 2, step * PERIOD
    rec = {"index": index, "kind": kind, "start": t, "end": None if ok is None else t,
           "ok": ok, "docks": 0, "collisions": 0, "reason": "" if ok is None else "why"}
    text = f"phase {index + 1}/{n}: {kind} " + (
        "begins" if ok is None else f"{'ok' if ok else 'FAILED'} after 0.00 s: why")
    return Event(swarm=SWARM, module=sender, step=step, sim_time=t, kind="phase", text=text,
                 data=rec)


def split_script() -> list[BaseModel]:
    """A split of m1 <- m2 <- m3 (step 1 to 4: both links open), then a hold that fails at 7;
    the chain is published again after every undock, as the coordinator does."""
    def h(step: int) -> dict[str, object]:
        return {"swarm": SWARM, "module": "coordinator", "step": step, "sim_time": step * PERIOD}

    both = [("m2", "m1"), ("m3", "m2")]
    out: list[BaseModel] = [Chain(**h(0), head="m1", links=both, order=["m1", "m2", "m3"]),
                            phase_event(1, 0, "split")]
    for step, (f, lead), links in ((3, both[0], both[1:]), (4, both[1], [])):
        out += [Event(**h(step), kind="undocked", text=f"{f} left {lead}",
                      data={"follower": f, "leader": lead}),
                Chain(**h(step), head="m1", links=links, order=["m1", "m2", "m3"])]
    out += [phase_event(4, 0, "split", ok=True), phase_event(4, 1, "hold"),
            phase_event(7, 1, "hold", ok=False),
            Event(**h(7), kind="phase", text="phase ?", data={"index": -1})]  # no record
    return out


def static_column(path: Path, entity: str, name: str) -> list[object]:
    values: list[object] = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and chunk.is_static:
            batch = chunk.to_record_batch()
            if name in batch.column_names:
                values += batch.column(name).to_pylist()
    return values


def test_phases_are_events_bars_and_the_chain_loses_its_links(tmp_path: Path) -> None:
    path = tmp_path / "phases.rrd"
    log = RerunLog(scenario_config(), path)
    for msg in split_script():
        log.on_message(msg)
    log.close()
    verify(path)
    assert log.counts["bad_phase"] == 1 and log.counts["Event"] == 7
    # (a) every phase event is a line of the event log, at its own step; a failure is a WARN
    texts = [t[0] for t in column(path, "/events", "TextLog:text")]
    levels = [x[0] for x in column(path, "/events", "TextLog:level")]
    steps = column(path, "/events", "step")
    lines = [(s, t, lv) for s, t, lv in zip(steps, texts, levels, strict=True)
             if t.startswith("phase 1/") or t.startswith("phase 2/")]
    assert [(s, t.split(":")[1].strip()) for s, t, _ in lines] == [
        (1, "split begins"), (4, "split ok after 0.00 s"), (4, "hold begins"),
        (7, "hold FAILED after 0.00 s")]
    assert [lv for *_, lv in lines] == ["INFO", "INFO", "INFO", "WARN"]
    assert any(t == "undocked: m2 left m1" for t in texts)
    # (b) one bar per phase: the value index + 1 at its begin and at its end, named k/n kind
    for k, kind, (begin, end) in ((1, "split", (1, 4)), (2, "hold", (4, 7))):
        entity = f"/scenario/phase/{k}"
        assert column(path, entity, "step") == [begin, end]
        assert [v[0] for v in column(path, entity, "Scalars:scalars")] == [k, k]
        times = [t.total_seconds() for t in column(path, entity, "sim_time")]
        assert times == pytest.approx([begin * PERIOD, end * PERIOD])
        assert static_column(path, entity, "SeriesLines:names") == [[f"{k}/2 {kind}"]]
    assert "/scenario/phase/0" not in entity_timelines(path)  # the record-less event: no bar
    # (c) the chain's edges follow the links down to none (an empty row, not a stale graph)
    edges = []
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/chain" and "GraphEdges:edges" in batch.column_names:
            edges += zip(batch.column("step").to_pylist(),
                         batch.column("GraphEdges:edges").to_pylist(), strict=True)
    assert [(s, [(x["first"], x["second"]) for x in e]) for s, e in edges] == [
        (0, [("m2", "m1"), ("m3", "m2")]), (3, [("m3", "m2")]), (4, [])]


def test_the_trajectory_table_names_the_scenario_phase_of_each_step(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    from recorder.trajectories import COLUMNS, TrajectoryTable

    config = make_config()
    assert COLUMNS == ("step", "sim_time", "module", "x", "y", "psi", "phi", "v", "omega",
                       "phase", "leader", "scenario_phase")
    table = TrajectoryTable()
    for msg in script(config):
        table.add(msg)
    assert set(table.columns()["scenario_phase"]) == {""}  # no phase event heard: none
    version = table.version
    for msg in (phase_event(2, 0, "split"), phase_event(5, 0, "split", ok=True),
                phase_event(5, 1, "disperse"), phase_event(8, 1, "disperse", ok=True),
                phase_event(8, 1, "noise", sender="m2"),  # not the coordinator's: ignored
                Event(swarm=SWARM, module="coordinator", step=9, sim_time=0.45, kind="phase",
                      data={"kind": "no index"})):
        table.add(msg)
    assert table.version == version + 4  # the four phase events, not the others
    table.write(tmp_path / "t.parquet")
    t = pq.read_table(tmp_path / "t.parquet").to_pydict()
    assert list(t) == list(COLUMNS)
    by_step = dict(zip(t["step"], t["scenario_phase"], strict=True))
    # before the first phase: the first; the step one ends and the next begins: the next; the
    # step a phase ends at is still its own; after the last ended: none
    assert by_step == {0: "split", 1: "split", 2: "split", 3: "split", 4: "split",
                       5: "disperse", 6: "disperse", 7: "disperse", 8: "disperse",
                       9: "", 10: "", 11: ""}


def test_a_resumed_recorder_names_no_phase_before_the_first_it_heard() -> None:
    from recorder.trajectories import PhaseSteps

    p = PhaseSteps()
    p.take(phase_event(6, 2, "hold", ok=True))  # heard only its end: it began before
    p.take(phase_event(6, 3, "reassemble"))
    assert p.kinds([3, 6, 7, 40]) == ["hold", "reassemble", "reassemble", "reassemble"]
    q = PhaseSteps()
    q.take(phase_event(6, 3, "reassemble"))  # phase 4 of 4: what came before is unknown
    assert q.kinds([3, 6]) == ["", "reassemble"]


def test_the_world_view_frames_where_a_scenario_sends_the_modules():
    from artpark_protocol.config import load_config
    from recorder.geometry import world_bounds

    c = load_config(Path(__file__).resolve().parents[1] / "configs" / "reconfigure.yaml")
    (x0, x1), (ny1, ny0) = world_bounds(c, margin=0.0)
    region = next(p.spec.region for p in c.phases() if p.kind == "disperse")
    (cx, cy), (w, h) = region.centre, region.area
    assert x0 <= cx - w / 2 and x1 >= cx + w / 2 and -ny0 <= cy - h / 2 and -ny1 >= cy + h / 2
    tail = c.module(c.start.chain[-1])  # backs out 4 x 0.3 m along the chain
    assert x0 <= tail.x - 4 * 0.3 + 1e-9
    plain = c.model_copy(update={"scenario": None})
    assert world_bounds(plain, margin=0.0)[0][1] - world_bounds(plain, margin=0.0)[0][0] < w


def test_the_world_view_frames_the_path_a_drive_takes():
    from artpark_core import chain_model as cm
    from artpark_protocol.config import load_config
    from recorder.geometry import drive_path, world_bounds

    c = load_config(Path(__file__).resolve().parents[1] / "configs" / "drive.yaml")
    spec = c.phases()[1].spec
    path = drive_path(c.module("m1").q0(), spec, ds=0.01)
    # the head's P as the chain model drives it (from a straight chain at m1's start)
    robots = [c.robot_for(m) for m in c.module_ids]
    z0 = np.zeros(cm.state_size(5))
    z0[:3] = c.module("m1").q0()[:3]
    _, zs = cm.drive(z0, spec.speed, spec.curvature_at, spec.length / spec.speed, 0.01, robots)
    assert math.dist(path[-1], zs[-1, :2]) < 0.02
    (x0, x1), (ny1, ny0) = world_bounds(c, margin=0.0)
    assert all(x0 - 0.01 <= x <= x1 + 0.01 and -ny0 - 0.01 <= y <= -ny1 + 0.01
               for x, y in path)  # (the view's path is drawn every 5 cm)


def test_a_stage_task_draws_its_way_through_the_via_points_until_the_next_task(
        tmp_path: Path) -> None:
    """m2 stands at its start and is sent to stage by way of two via-points: its plan is the
    strip start → vias → staging pose, with the pose's heading; sent to dock, it is cleared."""
    config = make_config()
    path = tmp_path / "plan.rrd"
    log = RerunLog(config, path)

    def h(step: int, sender: str = "coordinator") -> dict[str, object]:
        return {"swarm": SWARM, "module": sender, "step": step, "sim_time": step * PERIOD}

    q = config.module("m2").q0()
    log.on_message(ModuleState(**h(0, "m2"), q=list(q), phase="idle"))
    via = [[-0.8, 1.0, 0.0], [-2.0, 1.0, 0.0]]
    log.on_message(Assignment(**h(1), to="m2", task="stage", leader="m1",
                              pose=[-1.5, 0.3, 0.2], via=via))
    log.on_message(Assignment(**h(4), to="m2", task="dock", leader="m1"))
    log.close()
    assert column(path, "/world/m2/plan", "step") == [1, 4]
    strips = column(path, "/world/m2/plan", "LineStrips2D:strips")
    assert np.allclose(strips[0][0], [q[:2], [-0.8, 1.0], [-2.0, 1.0], [-1.5, 0.3]])
    assert not strips[1]  # cleared by the dock task
    origins = column(path, "/world/m2/plan/pose", "Arrows2D:origins")
    vectors = column(path, "/world/m2/plan/pose", "Arrows2D:vectors")
    assert np.allclose(origins[0], [[-1.5, 0.3]]) and not origins[1]
    assert np.allclose(np.arctan2(vectors[0][0][1], vectors[0][0][0]), 0.2)
