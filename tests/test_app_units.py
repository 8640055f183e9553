"""The application's pure parts: the live progress display and the run's summary."""

from __future__ import annotations

import json
import math
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from rich.console import Console

from artpark_protocol.config import SwarmConfig
from artpark_protocol.keys import KeySpace
from artpark_protocol.messages import (
    Chain,
    CollisionRecord,
    DockRecord,
    Event,
    FaultRecord,
    FinalPose,
    ModuleResult,
    ModuleState,
    RunResult,
    Telemetry,
    TruthView,
    encode,
)
from artpark_protocol.runtime import EXIT_BUSY
from artpark_swarm.progress import EVENT_LINES, Listener, Progress
from artpark_swarm.summary import build_summary, print_summary, result_of
from artpark_swarm.supervisor import ending

CONFIG = SwarmConfig.model_validate({
    "swarm": "s",
    "modules": [{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0.2}],
})


def h(sender: str, step: int) -> dict:
    return {"swarm": "s", "module": sender, "step": step, "sim_time": step * 0.05}


def render(table: object) -> str:
    con = Console(width=120, record=True, color_system=None)
    con.print(table)
    return con.export_text()


# ---------------------------------------------------------------------------------------------
# progress


@contextmanager
def hub_and_listener(telemetry: bool = True) -> Iterator[tuple[Any, Listener, KeySpace]]:
    """A hub on a free loopback port and the launcher's listener on it (real zenoh)."""
    from artpark_protocol.config import ZenohSettings
    from artpark_protocol.transport import open_session

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    cfg = CONFIG.model_copy(update={"zenoh": ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"])})
    with open_session(cfg.zenoh, hub=True) as hub:
        listener = Listener(cfg, None, telemetry=telemetry)
        try:
            yield hub, listener, KeySpace("s")
        finally:
            listener.close()


def test_the_launcher_listens_to_what_its_table_shows_and_not_to_the_clock():
    """Real zenoh on loopback: garbage on a state key reaches the launcher (a drop), garbage on
    the clock or a motion key does not (the hub forwards it nothing there); a state updates
    its row."""
    p = Progress(CONFIG)
    with hub_and_listener() as (hub, listener, keys):
        state = encode(ModuleState(**h("m1", 3), q=[0.0, 0.0, 0.0, 0.0], phase="holding"))
        deadline = time.monotonic() + 10.0
        while p.rows["m1"].phase != "holding":  # until the hub knows its subscriptions
            assert time.monotonic() < deadline, "no state within 10 s"
            hub.put(keys.state("m1"), state)
            time.sleep(0.02)
            listener.drain(p)
        for key in (keys.clock, keys.motion("m2"), keys.state("m2")):
            hub.put(key, b"{not json")
        deadline = time.monotonic() + 10.0
        while not p.drops.kinds:
            assert time.monotonic() < deadline, "the state key's garbage never came"
            time.sleep(0.02)
            listener.drain(p)
    # the clock's and the motion's garbage went first: had they come, they came before it
    assert sum(p.drops.kinds.values()) == 1  # the state key's only


@pytest.mark.parametrize("telemetry", [True, False])
def test_the_launcher_hears_telemetry_only_for_a_table(telemetry):
    """Real zenoh on loopback: telemetry and then a state of m1, again and again, until the
    state's phase shows; the telemetry's e came with it only to a listener that draws a table
    (``up`` with a terminal), not to one that prints event lines."""
    p = Progress(CONFIG)
    tel = encode(Telemetry(**h("m1", 3), truth=TruthView(e=0.25, heading_error=0.1)))
    state = encode(ModuleState(**h("m1", 3), q=[0.0, 0.0, 0.0, 0.0], phase="holding"))
    with hub_and_listener(telemetry) as (hub, listener, keys):
        deadline = time.monotonic() + 10.0
        while p.rows["m1"].phase != "holding" or (telemetry and math.isnan(p.rows["m1"].e)):
            assert time.monotonic() < deadline, "nothing within 10 s"
            hub.put(keys.telemetry("m1"), tel)
            hub.put(keys.state("m1"), state)
            time.sleep(0.02)
            listener.drain(p)
    assert (p.rows["m1"].e == 0.25) if telemetry else math.isnan(p.rows["m1"].e)


def test_progress_takes_only_payloads_that_make_sense():

    keys = KeySpace("s")
    p = Progress(CONFIG)
    honest = encode(ModuleState(**h("m2", 7), q=[-1, 0.2, 0, 0], phase="docking", leader="m1"))
    assert p.take(keys.state("m2"), honest) is None and p.step == 7
    hostile = [
        (keys.state("m2"), json.dumps({**h("m2", 2**63), "q": [0, 0, 0, 0], "phase": "idle"})),
        (keys.state("m2"), json.dumps({**h("m2", 9), "q": [1e308, 0, 0, 0], "phase": "idle"})),
        (keys.state("m2"), json.dumps({**h("m2", 10), "sim_time": 0.1, "q": [-1, 0.2, 0, 0],
                                       "phase": "idle"})),
        (keys.state("m1"), "not json"),
        (keys.coordinator_event, json.dumps({**h("coordinator", 5), "kind": "done"})),
    ]
    lines = [p.take(k, raw) for k, raw in hostile]
    assert [line.split("[")[2].split("]")[0] for line in lines if line] == [
        "step_range", "out_of_world", "sim_time", "malformed", "inconsistent"]
    assert all(line.startswith("[launcher] dropped message #") for line in lines if line)
    assert p.take(keys.state("m2"), hostile[0][1]) is None  # the second of a kind: counted
    assert p.drops.count == 6 and p.drops.kinds["step_range"] == 2
    assert p.step == 7 and p.rows["m2"].phase == "docking" and p.done is None


def test_progress_follows_states_telemetry_chain_and_events():
    p = Progress(CONFIG)
    assert p.on(ModuleState(**h("m2", 7), q=[0, 0, 0, 0], phase="docking", leader="m1")) is None
    p.on(Telemetry(**h("m2", 7), truth=TruthView(e=0.4321, heading_error=math.radians(12.5))))
    p.on(Chain(**h("coordinator", 7), head="m1", links=[("m2", "m1")]))
    line = p.on(Event(**h("coordinator", 8), kind="docked", text="m2 docked to m1"))
    assert line == "[   0.40 s] docked: m2 docked to m1"
    assert (p.step, p.chain, p.rows["m2"].phase, p.rows["m2"].leader) == (7, ["m1", "m2"],
                                                                        "docking", "m1")
    text = render(p.table())
    assert "step 7" in text and "0.432" in text and "12.50" in text and "docking" in text
    assert "m2 docked to m1" in text
    assert p.done is None


def test_progress_ignores_unknown_modules_and_keeps_the_last_events():
    p = Progress(CONFIG)
    p.on(ModuleState(**h("zz", 3), q=[0, 0, 0, 0], phase="idle"))
    assert set(p.rows) == {"m1", "m2"} and p.step == 0
    for k in range(EVENT_LINES + 3):
        p.on(Event(**h("coordinator", k), kind="joined", text=f"e{k}"))
    assert len(p.lines) == EVENT_LINES and p.lines[-1].endswith(f"e{EVENT_LINES + 2}")
    p.on(Event(**h("m1", 9), kind="stopped", text="not the coordinator's"))
    assert not any("not the coordinator" in x for x in p.lines)
    done = Event(**h("coordinator", 9), kind="done", text="assembled")
    p.on(done)
    assert p.done == done


def test_bus_text_is_never_markup():
    p = Progress(CONFIG)
    p.on(Event(**h("coordinator", 1), kind="fault", text="[/] [bold]oops[/bold"))
    p.on(ModuleState(**h("m1", 1), q=[0, 0, 0, 0], phase="idle", leader=None))
    assert "[/] [bold]oops[/bold" in render(p.table())


SCENARIO = SwarmConfig.model_validate({
    **CONFIG.model_dump(mode="json", exclude_unset=True),
    "start": {"chain": ["m1", "m2"], "head_pose": {"x": 0, "y": 0}},
    "scenario": [{"split": {"at": "all"}},
                 {"disperse": {"region": {"area": [4, 4], "centre": [0, 0]}}},
                 {"hold": {"time": 1.0}}, {"reassemble": {"order": ["m2", "m1"]}}],
})


def phase(step: int, index: int, kind: str, ok: bool | None = None) -> Event:
    t = step * 0.05
    return Event(**h("coordinator", step), kind="phase", text=f"phase {index + 1}/4: {kind}",
                 data={"index": index, "kind": kind, "start": t, "end": None if ok is None else t,
                       "ok": ok, "docks": 0, "collisions": 0, "reason": ""})


def test_the_table_shows_the_scenario_phase_under_way_from_the_latest_phase_event():
    def title() -> list[str]:
        lines = [x.strip() for x in render(p.table()).splitlines()]
        return lines[:lines.index(next(x for x in lines if x.startswith("┏")))]

    p = Progress(SCENARIO)
    p.on(ModuleState(**h("m1", 3), q=[0, 0, 0, 0], phase="idle"))
    assert p.scenario_phase == "" and title() == ["swarm s — step 3, t = 0.15 s"]
    steps = [(phase(1, 0, "split"), "phase 1/4 split"),
             (phase(40, 0, "split", ok=True), "phase 1/4 split ok"),
             (phase(40, 1, "disperse"), "phase 2/4 disperse"),
             (Event(**h("coordinator", 41), kind="phase", text="?", data={"index": "x"}),
              "phase 2/4 disperse"),  # no phase record: the last one stands
             (phase(90, 1, "disperse", ok=False), "phase 2/4 disperse FAILED")]
    for event, shown in steps:
        line = p.on(event)
        assert line is not None and line.endswith(event.text)  # still an event line too
        assert p.scenario_phase == shown
        assert title() == ["swarm s — step 3, t = 0.15 s", shown]
    odd = Progress(SCENARIO)
    odd.on(phase(2, 2, "[bold]hold[/bold]"))
    assert "phase 3/4 [bold]hold[/bold]" in render(odd.table())  # bus text: never markup


# ---------------------------------------------------------------------------------------------
# summary


def result() -> RunResult:
    final = FinalPose(x=-0.3, y=0.0, psi=0.01, phi=0.02)
    return RunResult(
        assembled=True, ok=True, reason="assembled", chain=["m1", "m2"], order=["m1", "m2"],
        steps=40,
        sim_time=1.95,
        modules={"m1": ModuleResult(final=FinalPose(x=0, y=0, psi=0, phi=0),
                                    front_coupler=[0.05, 0], rear_coupler=[-0.25, 0]),
                 "m2": ModuleResult(final=final, docked_to="m1", dock_time=1.9,
                                    front_coupler=[-0.25, 0.001], rear_coupler=[-0.55, 0.0])},
        docks=[DockRecord(follower="m2", leader="m1", sim_time=1.9, position_error=0.001,
                          heading_error_deg=0.2)],
        faults=[FaultRecord(module="m2", sim_time=0.5, kind="rejected")], dropped=3)


def test_the_summary_is_the_done_events_result_plus_what_the_launcher_knows():
    r = result()
    done = Event(**h("coordinator", 39), kind="done", text="assembled",
                 data=r.model_dump(mode="json"))
    got = result_of(done)
    assert got == r
    s = build_summary(CONFIG, got, {"m1": 11, "m2": 12}, 3.5, "run/recording.rrd")
    assert s["assembled"] and s["chain"] == ["m1", "m2"] and s["steps"] == 40
    assert s["modules"]["m2"] == {"pid": 12, **r.modules["m2"].model_dump(mode="json")}
    assert s["docks"] == [r.docks[0].model_dump()] and s["faults"][0]["kind"] == "rejected"
    assert (s["wall_time"], s["recording"]) == (3.5, "run/recording.rrd")
    assert s["collisions"] == [] and s["clean"] is True
    assert s["dock_position_error_median"] == s["dock_position_error_p95"] == 0.001
    json.dumps(s, allow_nan=False)


def test_the_summary_gives_median_and_p95_of_the_dock_errors():
    r = result()
    r.docks = [DockRecord(follower="m2", leader="m1", sim_time=1.0 + i, position_error=e,
                          heading_error_deg=0.1) for i, e in enumerate((0.004, 0.001, 0.002))]
    s = build_summary(CONFIG, r, {}, 1.0, "r.rrd")
    assert s["dock_position_error_median"] == pytest.approx(0.002)
    assert s["dock_position_error_p95"] == pytest.approx(0.0038)  # 0.002 + 0.9 * 0.002
    none = build_summary(CONFIG, None, {}, 1.0, "r.rrd")
    assert none["dock_position_error_median"] is None and none["dock_position_error_p95"] is None


def test_a_collision_makes_an_assembled_run_unclean(capsys):
    r = result()
    r.collisions = [CollisionRecord(a="m1", b="m2", sim_time=0.75, depth=0.0123,
                                    where=[-0.2, 0.05])]
    s = build_summary(CONFIG, r, {"m1": 11, "m2": 12}, 3.5, "r.rrd")
    assert s["assembled"] is True and s["clean"] is False
    assert s["collisions"] == [{"a": "m1", "b": "m2", "sim_time": 0.75, "depth": 0.0123,
                                "where": [-0.2, 0.05]}]
    assert build_summary(CONFIG, None, {}, 1.0, "r.rrd")["clean"] is False
    print_summary(s, "assembled")
    assert "collision m1 / m2: 12.3 mm deep at (-0.200, 0.050) at 0.75 s" in capsys.readouterr().out


@pytest.mark.parametrize("done", [
    None,
    Event(**h("coordinator", 1), kind="done", text="x", data={"assembled": "perhaps"}),
])
def test_without_a_valid_result_the_summary_says_nothing_was_assembled(done):
    assert result_of(done) is None
    s = build_summary(CONFIG, None, {"m1": 11}, 1.0, "r.rrd")
    assert s["assembled"] is False and s["chain"] == [] and s["steps"] == 0
    assert s["modules"]["m1"]["pid"] == 11 and s["modules"]["m1"]["final"] is None
    assert s["modules"]["m2"]["pid"] is None


def test_the_printed_summary_names_chain_docks_and_faults(capsys):
    s = build_summary(CONFIG, result(), {"m1": 11, "m2": 12}, 3.5, "run/recording.rrd")
    print_summary(s, "assembled")
    out = capsys.readouterr().out
    assert "ASSEMBLED: m1 <- m2" in out
    assert "dock m2 -> m1: 1.00 mm, 0.20 deg at 1.90 s" in out
    assert "dock position error: median 1.00 mm, p95 1.00 mm" in out
    assert "fault: m2 rejected at 0.50 s" in out
    assert "40 steps" in out and "(assembled)" in out
    assert "CPU:" not in out  # a summary the launcher did not count
    s["cpu"] = {"start_up": {"coordinator": 1.0, "recorder": 1.0, "modules": 2.5, "launcher": 0.5},
                "stepping": {"coordinator": 0.4, "recorder": 0.6, "modules": 1.2, "launcher": 0.2},
                "start_up_total": 5.0, "stepping_total": 2.4, "stepping_ms_per_step": 60.0,
                "modules_ms_per_step": 30.0, "stepping_wall": 1.3, "unknown": ["m2"]}
    print_summary(s, "assembled")
    assert ("CPU: start-up 5.0 s (modules 2.5 s); stepping 2.4 s in 1.3 s of wall, 60.0 ms a "
            "step: modules 1.2 s, coordinator 0.4 s, recorder 0.6 s, launcher 0.2 s (not "
            "counted: m2)") in capsys.readouterr().out
    print_summary(build_summary(CONFIG, None, {}, 1.0, "r.rrd"), "no result")
    assert "NOT assembled: -" in capsys.readouterr().out
    assert "recording:" not in out  # (none missing: no line)
    s["recording_missing"] = [[13, 81], [90, 90]]
    print_summary(s, "assembled")
    out = capsys.readouterr().out
    assert "recording: steps 13-81 are in no file" in out and "recording: step 90 is" in out


def test_the_help_says_what_the_tool_does_in_plain_words(capsys):
    """``--help`` of the command and of every subcommand: plain text, no docstring markup."""
    from artpark_swarm.cli import COMMANDS, build_parser

    helps = []
    for args in [["--help"], *([name, "--help"] for name in COMMANDS)]:
        with pytest.raises(SystemExit):
            build_parser().parse_args(args)
        helps.append(capsys.readouterr().out)
    assert "robot modules" in helps[0] and all(name in helps[0] for name in COMMANDS)
    for text in helps:
        for markup in ("``", ":func:", ":data:", ":class:", ":meth:", ":mod:"):
            assert markup not in text, text


def test_the_launcher_says_how_a_process_ended() -> None:
    assert ending("m2", -9) == "killed by signal 9" and ending("m2", 1) == "exit 1"
    assert "endless loop" in ending("coordinator", EXIT_BUSY)
    assert "logs/coordinator.log" in ending("coordinator", EXIT_BUSY)
