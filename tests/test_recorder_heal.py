"""The recording survives its recorder: a SIGKILLed recorder's file is repaired, a resumed one
continues the same Rerun recording in ``recording.1.rrd``, and a recorder waits out a lost
coordinator (``supervision.hub_timeout``).

Real processes (``python -m recorder RUN/launch/recorder.json``), real zenoh on loopback: the
test itself is the hub — a zenoh router with the coordinator's liveliness token — and publishes
a small swarm's ticks, states, telemetry and events step by step. Every wait has a deadline;
every process started is stopped in a ``finally``.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest

from artpark_protocol.checks import Rejected
from artpark_protocol.config import SwarmConfig
from artpark_protocol.errors import UserError
from artpark_protocol.ids import COORDINATOR, RECORDER
from artpark_protocol.keys import KeySpace
from artpark_protocol.launch import RecorderLaunch, read_launch, write_launch
from artpark_protocol.messages import (
    Chain,
    Event,
    ModuleState,
    RobotView,
    RunResult,
    Telemetry,
    Tick,
    TruthView,
    decode,
    encode,
)
from artpark_protocol.transport import open_session
from artpark_swarm.recordings import (
    next_recording,
    recording_files,
    repair,
    trajectory_files,
    verify,
)
from recorder.process import TickClock
from recorder.rerun_log import RerunLog
from recorder.trajectories import earlier_tables, instance_of, table_for
from recorder.viewer import rerun_executable

ROOT = Path(__file__).resolve().parents[1]
PERIOD = 0.05
PACE = 0.01
"""Wall seconds between two published steps (a 3-module run steps about this fast)."""
DEADLINE = 30.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_config(tmp: Path, hub_timeout: float = 20.0) -> tuple[SwarmConfig, Path]:
    """Three modules (m1 holds, m2 and m3 drive straight on), a fresh swarm name and port."""
    config = SwarmConfig.model_validate({
        "swarm": f"h{uuid.uuid4().hex[:10]}",
        "zenoh": {"listen": [f"tcp/127.0.0.1:{free_port()}"], "connect_timeout": 10.0},
        "sim": {"control_period": PERIOD, "duration": 100.0},
        "controller": {"name": "docking"},
        "modules": [
            {"id": "m1", "x": 0.0, "y": 0.0, "psi_deg": 0.0},
            {"id": "m2", "x": -0.8, "y": 0.4, "psi_deg": 0.0},
            {"id": "m3", "x": -1.6, "y": -0.4, "psi_deg": 0.0},
        ],
        "supervision": {"hub_timeout": hub_timeout},
    })
    path = tmp / "config.json"
    path.write_text(config.model_dump_json(indent=2))
    return config, path


class Hub:
    """The test's coordinator: the zenoh router on the config's endpoint, the coordinator's
    liveliness token, and the messages of a small run, step by step."""

    def __init__(self, config: SwarmConfig) -> None:
        import zenoh

        self.config = config
        self.keys = KeySpace(config.swarm)
        self.session = open_session(config.zenoh, hub=True)
        self.token = self.session.liveliness().declare_token(self.keys.alive(COORDINATOR))
        self.published = -1
        self.progress = self.session.declare_subscriber(self.keys.progress,
                                                        zenoh.handlers.FifoChannel(1 << 12))
        self.recorder_step = -1
        """the last tick the recorder said it took (its progress)"""

    def put(self, key: str, msg: Any) -> None:
        self.session.put(key, encode(msg))

    def h(self, sender: str, step: int) -> dict[str, Any]:
        return {"swarm": self.config.swarm, "module": sender, "step": step,
                "sim_time": step * PERIOD}

    def step(self, k: int) -> None:
        """Tick k and every module's state (and the drivers' telemetry) of step k."""
        self.put(self.keys.clock, Tick(**self.h(COORDINATOR, k)))
        for m in self.config.modules:
            moving = m.id != "m1"
            x = m.x + (0.1 * k * PERIOD if moving else 0.0)
            self.put(self.keys.state(m.id), ModuleState(
                **self.h(m.id, k), q=[x, m.y, 0.0, 0.0], phase="docking" if moving else "holding",
                leader={"m2": "m1", "m3": "m2"}.get(m.id)))
            if moving:
                self.put(self.keys.telemetry(m.id), Telemetry(
                    **self.h(m.id, k), truth=TruthView(e=1.0 - 0.001 * k, phi=0.0),
                    robot=RobotView(v=0.1, omega=0.0, controller="docking")))
        self.published = k

    def start(self) -> None:
        self.put(self.keys.chain, Chain(**self.h(COORDINATOR, 0), head="m1",
                                        order=["m1", "m2", "m3"]))

    def done(self) -> None:
        steps = self.published + 1
        result = RunResult(assembled=False, reason="test over", steps=steps,
                           sim_time=self.published * PERIOD)
        self.put(self.keys.coordinator_event, Event(
            **self.h(COORDINATOR, self.published), kind="done", text="done: test over",
            data=result.model_dump(mode="json")))

    def run(self, first: int, until: Callable[[int], bool]) -> int:
        """Publish steps from ``first`` at :data:`PACE` until ``until(step)`` (the last step
        published is the step it said yes after); the last step."""
        k = first
        deadline = time.monotonic() + DEADLINE
        while True:
            t0 = time.monotonic()
            self.step(k)
            if until(k):
                return k
            assert time.monotonic() < deadline, "the hub ran out of time"
            k += 1
            time.sleep(max(0.0, PACE - (time.monotonic() - t0)))

    def recorder_took(self, k: int) -> bool:
        """Whether the recorder has taken tick ``k`` (its progress says so)."""
        while (sample := self.progress.try_recv()) is not None:
            msg = decode(str(sample.key_expr), sample.payload.to_bytes())
            self.recorder_step = max(self.recorder_step, msg.step)
        return self.recorder_step >= k

    def recorder_alive(self) -> bool:
        replies = list(self.session.liveliness().get(self.keys.alive(RECORDER), timeout=1.0))
        return any(r.ok is not None for r in replies)

    def close(self) -> None:
        self.token.undeclare()
        self.session.close()


@pytest.fixture
def processes() -> Iterator[Callable[..., subprocess.Popen[bytes]]]:
    """Start ``python -m recorder LAUNCH``; whatever is still running is killed afterwards."""
    started: list[subprocess.Popen[bytes]] = []

    def start(run: Path, log_name: str, **spec: Any) -> subprocess.Popen[bytes]:
        launch = run / "launch" / f"{log_name}.json"
        launch.parent.mkdir(parents=True, exist_ok=True)
        write_launch(launch, RecorderLaunch(config=run / "config.json", **spec))
        (run / "logs").mkdir(exist_ok=True)
        with open(run / "logs" / f"{log_name}.log", "wb") as log:
            p = subprocess.Popen([sys.executable, "-m", "recorder", str(launch)], stdout=log,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 env={**os.environ, "PYTHONPATH": str(ROOT), "CI": "1",
                                      "PYTHONUNBUFFERED": "1"}, process_group=0)
        started.append(p)
        return p

    try:
        yield start
    finally:
        for p in started:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)


def wait_for(cond: Callable[[], bool], what: str, deadline_s: float = DEADLINE) -> None:
    deadline = time.monotonic() + deadline_s
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def wait_exit(p: subprocess.Popen[bytes], deadline_s: float = DEADLINE) -> int:
    try:
        return p.wait(timeout=deadline_s)
    except subprocess.TimeoutExpired:
        pytest.fail("the recorder did not exit in time")


def first_row(path: Path, entity: str, column: str) -> Any:
    """The first temporal value of ``entity``'s ``column`` in ``path``."""
    from rerun.chunk import RrdReader

    for ch in RrdReader(path).stream():
        if ch.entity_path == entity and not ch.is_static:
            return ch.to_record_batch().column(column).to_pylist()[0]
    raise AssertionError(f"no {entity} in {path}")


def census(path: Path) -> dict[str, Any]:
    """What a recording holds, read with Rerun's own reader: its stores (kind, recording id),
    the recording's chunks and rows, the steps it has data at (``plots``: of the time series
    alone), its text-log lines, its static entities."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a file without footer: read by a whole-file scan
        reader = RrdReader(path)
        stores = [(s.kind, s.application_id, s.recording_id)
                  for s in reader.recordings() + reader.blueprints()]
        chunks = rows = 0
        steps: set[int] = set()
        plots: set[int] = set()
        texts: dict[str, list[tuple[int, str]]] = {}
        static: set[str] = set()
        for ch in reader.stream():
            chunks += 1
            rows += ch.num_rows
            if ch.is_static:
                static.add(ch.entity_path)
                continue
            batch = ch.to_record_batch()
            if "step" in ch.timeline_names:
                ks = batch.column("step").to_pylist()
                steps.update(ks)
                if ch.entity_path.startswith("/plots/"):
                    plots.update(ks)
                if "TextLog:text" in batch.schema.names:
                    lines = batch.column("TextLog:text").to_pylist()
                    texts.setdefault(ch.entity_path, []).extend(
                        (k, t[0] if isinstance(t, list) else t)
                        for k, t in zip(ks, lines, strict=True))
    return {"stores": stores, "chunks": chunks, "rows": rows, "steps": steps, "plots": plots,
            "texts": texts, "static": static}


# ---------------------------------------------------------------------------------------------
# units


def test_recording_files_in_order_and_the_next_one(tmp_path: Path) -> None:
    assert recording_files(tmp_path) == []
    assert recording_files(tmp_path / "missing") == []
    assert next_recording(tmp_path) == tmp_path / "recording.rrd"
    (tmp_path / "recording.rrd").write_bytes(b"")
    assert next_recording(tmp_path) == tmp_path / "recording.1.rrd"
    for name in ("recording.10.rrd", "recording.2.rrd", "recording.1.rrd"):
        (tmp_path / name).write_bytes(b"")
    # not a recording of the run: other names, a leading zero, a temporary file, a directory
    for name in ("recording.0.rrd", "recording.01.rrd", "recording.x.rrd", "other.rrd",
                 "recording.rrd.tmp", ".recording.repair.rrd", "recording.3.rrd.part"):
        (tmp_path / name).write_bytes(b"")
    (tmp_path / "recording.4.rrd").mkdir()
    assert [p.name for p in recording_files(tmp_path)] == [
        "recording.rrd", "recording.1.rrd", "recording.2.rrd", "recording.10.rrd"]
    assert next_recording(tmp_path) == tmp_path / "recording.11.rrd"


def test_trajectory_tables_are_named_after_their_recordings(tmp_path: Path) -> None:
    assert table_for(tmp_path / "recording.rrd") == tmp_path / "trajectories.parquet"
    assert table_for(tmp_path / "recording.3.rrd") == tmp_path / "trajectories.3.parquet"
    assert table_for(tmp_path / "odd.rrd") == tmp_path / "trajectories.parquet"
    assert instance_of(tmp_path / "recording.rrd") == 0
    assert instance_of(tmp_path / "recording.12.rrd") == 12
    assert instance_of(tmp_path / "odd.rrd") is None
    for name in ("recording.rrd", "recording.2.rrd", "trajectories.parquet",
                 "trajectories.2.parquet"):
        (tmp_path / name).write_bytes(b"")
    # instance 3 follows 0, 1 (killed before it wrote a table) and 2
    assert earlier_tables(tmp_path / "recording.3.rrd") == [
        tmp_path / "trajectories.parquet", tmp_path / "trajectories.2.parquet"]
    assert earlier_tables(tmp_path / "recording.rrd") == []
    assert trajectory_files(tmp_path) == [tmp_path / "trajectories.parquet",
                                          tmp_path / "trajectories.2.parquet"]


def test_a_resumed_launch_needs_the_recording_id(tmp_path: Path) -> None:
    spec = RecorderLaunch(config=tmp_path / "c.json", rrd=tmp_path / "recording.1.rrd",
                          recording_id="run-1", resume=True)
    write_launch(tmp_path / "r.json", spec)
    assert read_launch(tmp_path / "r.json", RecorderLaunch) == spec
    (tmp_path / "bad.json").write_text('{"config": "c", "rrd": "r.rrd", "resume": true}')
    with pytest.raises(UserError, match=r"bad\.json: resume: .*recording_id"):
        read_launch(tmp_path / "bad.json", RecorderLaunch)
    (tmp_path / "bad.json").write_text('{"config": "c", "rrd": "r.rrd", "recording_id": "a/b"}')
    with pytest.raises(UserError, match=r"bad\.json: recording_id"):
        read_launch(tmp_path / "bad.json", RecorderLaunch)


def test_the_tick_clock_after_a_resume_and_a_return() -> None:
    fresh = TickClock()
    with pytest.raises(Rejected, match="more than one step ahead"):
        fresh.take(5)
    assert fresh.take(0) and fresh.take(1)
    resumed = TickClock(resume=True)
    assert resumed.waiting and resumed.take(417) and resumed.last == 417
    with pytest.raises(Rejected, match="more than one step ahead"):  # then one at a time
        resumed.take(419)
    with pytest.raises(Rejected, match="already stepped"):
        resumed.take(417)
    assert resumed.take(418)
    resumed.rejoin()  # the coordinator is back: a repeat of a step already taken is dropped
    assert not resumed.take(418) and not resumed.take(410) and resumed.last == 418
    with pytest.raises(Rejected, match="more than one step ahead"):
        resumed.take(420)
    assert resumed.take(419) and not resumed.rejoined
    with pytest.raises(Rejected, match="already stepped"):  # the return is over
        resumed.take(419)


def test_a_resumed_rerun_log_is_usable_alone_and_marks_the_gap(tmp_path: Path) -> None:
    config, _ = make_config(tmp_path)
    hub_h = {"swarm": config.swarm, "module": "m2"}
    first = RerunLog(config, tmp_path / "recording.rrd", recording_id="run-7")
    for k in range(3):
        first.on_message(ModuleState(**hub_h, step=k, sim_time=k * PERIOD,
                                     q=[-0.8 + 0.01 * k, 0.4, 0.0, 0.0], phase="idle"))
    first.close()
    again = RerunLog(config, tmp_path / "recording.1.rrd", recording_id="run-7", resume=True)
    again.note(40, 40 * PERIOD, "recorder resumed at step 40")
    again.on_message(ModuleState(**hub_h, step=40, sim_time=40 * PERIOD,
                                 q=[-0.5, 0.4, 0.0, 0.0], phase="idle"))
    again.close()
    a, b = census(tmp_path / "recording.rrd"), census(tmp_path / "recording.1.rrd")
    assert verify(tmp_path / "recording.rrd") is None
    assert verify(tmp_path / "recording.1.rrd") is None
    assert [s[2] for s in a["stores"] if s[0] == "recording"] == ["run-7"]
    assert [s[2] for s in b["stores"] if s[0] == "recording"] == ["run-7"]
    assert any(s[0] == "blueprint" for s in b["stores"])
    assert {"/world", "/world/grid", "/config", "/world/m2/front"} <= b["static"]
    assert b["texts"]["/events/recorder"] == [(40, "recorder resumed at step 40")]
    assert b["steps"] == {40}  # no chain nodes at step 0 in the resumed file
    assert 0 in a["steps"]


def test_repair_keeps_a_sound_file_and_mends_a_cut_one(tmp_path: Path) -> None:
    config, _ = make_config(tmp_path)
    sound = tmp_path / "recording.rrd"
    log = RerunLog(config, sound, recording_id="run-8")
    for k in range(400):
        log.on_message(ModuleState(swarm=config.swarm, module="m2", step=k, sim_time=k * PERIOD,
                                   q=[-0.8 + 0.001 * k, 0.4, 0.0, 0.0], phase="idle"))
        log.on_message(Telemetry(swarm=config.swarm, module="m2", step=k, sim_time=k * PERIOD,
                                 robot=RobotView(v=0.1, omega=0.0)))
    log.close()
    whole = census(sound)
    assert repair(sound) and verify(sound) is None
    again = census(sound)
    assert (again["chunks"], again["rows"], again["steps"], again["stores"]) == (
        whole["chunks"], whole["rows"], whole["steps"], whole["stores"])
    # cut in the middle of a message: what comes before the cut is kept, with a footer
    cut = tmp_path / "recording.1.rrd"
    cut.write_bytes(sound.read_bytes()[: sound.stat().st_size * 2 // 5])  # the footer is big
    assert verify(cut) is not None
    assert repair(cut) and verify(cut) is None
    kept = census(cut)
    assert kept["stores"] == whole["stores"]
    assert 0 < kept["chunks"] < whole["chunks"] and kept["steps"] <= whole["steps"]
    assert min(kept["steps"]) == 0 and not list(tmp_path.glob(".*"))  # no temporary left
    assert not repair(tmp_path / "missing.rrd")


# ---------------------------------------------------------------------------------------------
# processes


def test_a_killed_recorder_is_repaired_and_a_resumed_one_continues_the_recording(
    tmp_path: Path, processes: Callable[..., subprocess.Popen[bytes]]
) -> None:
    run = tmp_path / "run"
    run.mkdir()
    config, _ = make_config(run)
    rid = f"run-{uuid.uuid4().hex}"
    hub = Hub(config)
    try:
        first = processes(run, "recorder", rrd=next_recording(run), recording_id=rid)
        wait_for(hub.recorder_alive, "the first recorder's token")
        hub.start()
        # 3 s of steps: long enough for the recorder to write its trajectory table once
        t0 = time.monotonic()
        killed_at = hub.run(0, lambda k: time.monotonic() - t0 > 3.0)
        os.killpg(first.pid, signal.SIGKILL)
        assert wait_exit(first) == -signal.SIGKILL
        rec0 = run / "recording.rrd"
        reason = verify(rec0)
        assert reason is not None and "footer" in reason.lower()
        before = census(rec0)
        t_repair = time.monotonic()
        assert repair(rec0)
        t_repair = time.monotonic() - t_repair
        assert verify(rec0) is None
        after = census(rec0)
        # nothing readable is lost: the same chunks, rows and steps, one recording, our id
        assert (after["chunks"], after["rows"]) == (before["chunks"], before["rows"])
        assert after["steps"] == before["steps"] and after["stores"] == before["stores"]
        lost = killed_at - max(after["steps"])
        lost_plots = killed_at - max(after["plots"])
        print(f"SIGKILL at step {killed_at}: the file holds steps up to {max(after['steps'])} "
              f"({lost} lost; plots {lost_plots}); repair kept {after['chunks']} of "
              f"{before['chunks']} chunks, {after['rows']} of {before['rows']} rows, in "
              f"{t_repair:.2f} s")
        # at most 0.75 s of steps (measured: up to 0.26 s; the plots once lost every step)
        assert max(lost, lost_plots) <= 0.75 / PACE

        # the run goes on while its recorder is away; a resumed one takes over
        assert next_recording(run) == run / "recording.1.rrd"
        second = processes(run, "recorder.1", rrd=run / "recording.1.rrd", recording_id=rid,
                           resume=True)
        back = hub.run(killed_at + 1, lambda k: hub.recorder_alive())
        last = hub.run(back + 1, lambda k: k >= back + 100)
        hub.done()
        assert wait_exit(second) == 0
    finally:
        hub.close()

    rec1 = run / "recording.1.rrd"
    assert [p.name for p in recording_files(run)] == ["recording.rrd", "recording.1.rrd"]
    assert verify(rec1) is None
    a, b = census(rec0), census(rec1)
    assert {s[2] for s in a["stores"] + b["stores"] if s[0] == "recording"} == {rid}
    assert any(s[0] == "blueprint" for s in b["stores"])
    assert {"/world/grid", "/config", "/world/m2/front"} <= b["static"]  # usable alone
    # m2's trail after the gap starts where m2 started: taken from the first table
    trail = first_row(rec1, "/world/m2/trail/0", "LineStrips2D:strips")[0]
    assert trail[0] == pytest.approx([-0.8, 0.4])
    resumed_at = min(b["steps"])
    assert b["texts"]["/events/recorder"] == [(resumed_at, f"recorder resumed at step "
                                               f"{resumed_at} (the steps before are in the "
                                               "run's earlier recording files, but for what "
                                               "the lost recorder had not written: "
                                               "summary.json, recording_missing)")]
    # the gap: bounded by the restart (the step published as its token was seen, or the next)
    assert max(a["steps"]) < resumed_at <= back + 1
    assert max(b["steps"]) == last
    assert b["steps"] == set(range(resumed_at, last + 1))  # every step after the gap
    print(f"gap: steps {max(a['steps']) + 1}..{resumed_at - 1} "
          f"({resumed_at - max(a['steps']) - 1} steps; the new recorder was up at {back})")

    # one timeline: Rerun merges both files into one recording with both sides of the gap
    both = tmp_path / "both.rrd"
    r = subprocess.run([rerun_executable(), "rrd", "merge", "-o", str(both), str(rec0),
                        str(rec1)], capture_output=True, env={**os.environ, "CI": "1"},
                       timeout=60)
    assert r.returncode == 0, r.stderr
    merged = census(both)
    assert [s for s in merged["stores"] if s[0] == "recording"] == [
        ("recording", "artpark-swarm", rid)]
    assert merged["steps"] == a["steps"] | b["steps"]

    # the trajectory tables: the first recorder's as written before the kill, the second's whole
    assert trajectory_files(run) == [run / "trajectories.parquet",
                                     run / "trajectories.1.parquet"]
    t0_steps = set(pq.read_table(run / "trajectories.parquet").column("step").to_pylist())
    t1 = pq.read_table(run / "trajectories.1.parquet").to_pylist()
    assert t0_steps and max(t0_steps) < resumed_at and 0 in t0_steps
    assert {r["step"] for r in t1} == set(range(resumed_at, last + 1))
    assert len(t1) == 3 * (last - resumed_at + 1)
    assert all(math.isfinite(r["v"]) for r in t1 if r["module"] != "m1")


def test_a_resumed_recorder_that_hears_done_before_any_tick_ends_the_recording(
    tmp_path: Path, processes: Callable[..., subprocess.Popen[bytes]]
) -> None:
    """A recorder started in place of a hung one while the coordinator waited for the run's
    last Tick to be taken hears no tick, only ``done``: it records that and exits (before, it
    dropped it as coming before its first tick and waited on)."""
    run = tmp_path / "run"
    run.mkdir()
    config, _ = make_config(run)
    hub = Hub(config)
    try:
        second = processes(run, "recorder.1", rrd=run / "recording.1.rrd",
                           recording_id=f"run-{uuid.uuid4().hex}", resume=True)
        wait_for(hub.recorder_alive, "the resumed recorder's token")
        hub.published = 296  # the run's last step, ticked before this recorder came
        hub.done()
        assert wait_exit(second, 10.0) == 0  # while the hub (and its token) are still there
    finally:
        hub.close()
    rec1 = run / "recording.1.rrd"
    assert verify(rec1) is None
    texts = census(rec1)["texts"]
    assert [k for lines in texts.values() for k, t in lines if "done" in t] == [296], texts


def test_a_recorder_waits_out_a_lost_coordinator(
    tmp_path: Path, processes: Callable[..., subprocess.Popen[bytes]]
) -> None:
    run = tmp_path / "run"
    run.mkdir()
    config, _ = make_config(run, hub_timeout=20.0)
    hub = Hub(config)
    rec = processes(run, "recorder", rrd=run / "recording.rrd", recording_id="run-lost")
    log = run / "logs" / "recorder.log"
    try:
        wait_for(hub.recorder_alive, "the recorder's token")
        hub.start()
        lost = hub.run(0, lambda k: k >= 60)
        # (closed at once, the session could drop the last tick still queued to go)
        wait_for(lambda: hub.recorder_took(lost), "the recorder taking the last tick")
        hub.close()  # the coordinator dies: its token goes, the router with it
        wait_for(lambda: "coordinator lost at step" in log.read_text(), "the loss in the log")
        assert rec.poll() is None  # still recording, waiting
        hub = Hub(config)  # a new coordinator on the same endpoint
        wait_for(hub.recorder_alive, "the recorder reconnecting")
        wait_for(lambda: "coordinator back at step" in log.read_text(), "the return in the log")
        hub.step(lost)  # a restarted coordinator may tick its last step again
        last = hub.run(lost + 1, lambda k: k >= lost + 40)
        hub.done()
        assert wait_exit(rec) == 0
    finally:
        hub.close()
    rec0 = run / "recording.rrd"
    assert verify(rec0) is None
    c = census(rec0)
    assert c["steps"] == set(range(0, last + 1))
    notes = c["texts"]["/events/recorder"]
    assert len(notes) == 2 and [k for k, _ in notes] == [lost, lost]
    assert notes[0][1] == f"coordinator lost at step {lost}: waiting up to 20 s for it"
    assert notes[1][1].startswith(f"coordinator back at step {lost} after ")
    text = log.read_text()
    assert "repeated by the coordinator" in text and " ERROR " not in text


def test_a_recorder_gives_up_on_a_coordinator_that_stays_away(
    tmp_path: Path, processes: Callable[..., subprocess.Popen[bytes]]
) -> None:
    run = tmp_path / "run"
    run.mkdir()
    config, _ = make_config(run, hub_timeout=1.5)
    hub = Hub(config)
    rec = processes(run, "recorder", rrd=run / "recording.rrd")
    try:
        wait_for(hub.recorder_alive, "the recorder's token")
        lost = hub.run(0, lambda k: k >= 30)
        wait_for(lambda: hub.recorder_took(lost), "the recorder taking the last tick")
    finally:
        hub.close()
    t0 = time.monotonic()
    assert wait_exit(rec) == 1
    waited = time.monotonic() - t0
    assert 1.5 <= waited < 15.0
    assert verify(run / "recording.rrd") is None  # closed properly: footer written
    c = census(run / "recording.rrd")
    assert max(c["steps"]) == lost
    assert [k for k, _ in c["texts"]["/events/recorder"]] == [lost, lost]
    assert c["texts"]["/events/recorder"][1][1] == (
        f"coordinator not back after 1.5 s: the recording ends at step {lost}")
    text = (run / "logs" / "recorder.log").read_text()
    assert "did not come back within 1.5 s" in text
    assert (run / "trajectories.parquet").is_file()
