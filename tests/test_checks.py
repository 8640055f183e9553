"""The semantic checks of the protocol (artpark_protocol.checks): what a well-formed message must
also mean, each rule on its own, the clock and motion rules, and the honest plant against them
(no processes, no network)."""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest

from artpark_core.plant import Plant
from artpark_protocol import checks as C
from artpark_protocol.config import SwarmConfig
from artpark_protocol.keys import KeySpace
from artpark_protocol.messages import (
    MALFORMED,
    Assignment,
    Chain,
    Event,
    Header,
    ModuleState,
    Motion,
    Rejected,
    Resume,
    RobotView,
    RunResult,
    Status,
    Telemetry,
    Tick,
    TruthView,
)
from artpark_protocol.runtime import DropCounter

CONFIG = SwarmConfig.model_validate({
    "swarm": "s",
    "sim": {"duration": 10.0, "control_period": 0.05, "dt": 0.01},
    "controller": {"name": "docking"},
    "modules": [{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": -1, "y": 0.2},
                {"id": "m3", "x": -2, "y": 0, "phi_deg": 10}],
})
B = C.Bounds.of(CONFIG)
KS = KeySpace("s")
RESULT = RunResult(assembled=True, reason="assembled", chain=["m1", "m2"], order=["m1", "m2"],
                   steps=8, sim_time=0.35).model_dump(mode="json")
COLLISION = {"a": "m2", "b": "m3", "sim_time": 0.1, "depth": 0.01, "where": [0.1, -0.2]}


def h(sender: str, step: int, sim_time: float | None = None) -> dict:
    return {"swarm": "s", "module": sender, "step": step,
            "sim_time": step * 0.05 if sim_time is None else sim_time}


def state(m: str = "m2", step: int = 4, q: list[float] | None = None, phase: str = "docking",
          leader: str | None = "m1", docked_to: str | None = None) -> ModuleState:
    q = q if q is not None else [*(CONFIG.module(m).q0()[:2]), 0.0, 0.0]
    return ModuleState(**h(m, step), q=q, phase=phase, leader=leader, docked_to=docked_to)


def kind(fn, *args) -> str | None:
    """The kind of Rejected ``fn(*args)`` raises, None when it passes."""
    try:
        fn(*args)
    except Rejected as exc:
        return exc.kind
    return None


def test_the_bounds_come_from_the_config():
    assert B.modules == {"m1", "m2", "m3"} and B.max_steps == 200 and B.period == 0.05
    assert B.start["m2"] == (-1, 0.2) and B.speed["m2"] == 0.3
    assert B.phi_max["m1"] == pytest.approx(math.radians(60)) and B.joint_rate["m1"] == 1.0
    reach = 0.3 * 10.0 + C.WORLD_MARGIN  # the fastest module for the whole run, plus the margin
    assert B.world == pytest.approx((-2 - reach, -reach, reach, 0.2 + reach))
    free = C.Bounds.of(SwarmConfig.model_validate({
        "swarm": "s", "controller": {"name": "paper"},
        "robot": {"limits": {"v_max": None, "omega_max": None, "phi_max_deg": None}},
        "modules": [{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": 1, "y": 0,
                                                   "robot": {"limits": {"v_max": 0.5}}}]}))
    assert free.speed == {"m1": C.UNLIMITED_SPEED, "m2": 0.5}
    assert free.joint_rate["m1"] is None and free.phi_max["m1"] == math.pi


HONEST: list[Header] = [
    Tick(**h("coordinator", 0)),
    Tick(**h("coordinator", 200)),
    Tick(**h("coordinator", 5), states=[state("m1", 4, phase="holding", leader=None), state(),
                                       state("m3", 2, phase="idle", leader=None)]),
    state(),
    state("m1", 3, phase="holding", leader=None),
    state("m2", 0, phase="idle", leader=None),
    state("m2", 40, q=[-0.5, 0.3, 0.4, 0.9], phase="docked", docked_to="m1"),
    Telemetry(**h("m2", 4)),
    Telemetry(**h("m2", 4), truth=TruthView(target_frame=[-0.35, 0.0, 0.0], e=0.7, theta1=-3.0,
                                            theta2=2.0, phi=0.1, heading_error=0.2),
              robot=RobotView(controller="docking", bearings=[0.1, math.nan, -3.14],
                              estimate=[-0.6, 0.1, 0.0, 0.0], v=0.3, omega=-1.0, progress=0.5,
                              resection_quality=1e-3, position_std=2.0)),
    Event(**h("coordinator", 0), kind="joined", text="m1 joined", data={"module": "m1"}),
    Event(**h("coordinator", 7), kind="done", text="assembled", data=RESULT),
    Event(**h("coordinator", 7), kind="collision", text="m2 hits m3", data=COLLISION),
    Event(**h("m2", 5), kind="dropped", data={"count": 1}),
    Event(**h("coordinator", 7), kind="phase", text="phase 1/2: split begins",
          data={"index": 0, "kind": "split", "start": 0.35}),
    Event(**h("m2", 5), kind="undocked", data={"task": "undock", "leader": "m1"}),
    Motion(**h("m2", 5), q=[-0.99, 0.21, 0.4, 0.2], rear=[0.1, -0.3]),
    Assignment(**h("coordinator", 1), to="m2", task="dock", leader="m1"),
    Assignment(**h("coordinator", 1), to="m2", task="undock", leader="m1", distance=0.6,
               speed=0.15),
    Assignment(**h("coordinator", 1), to="m2", task="stage", pose=[1.0, 2.0, 0.5]),
    Assignment(**h("coordinator", 1), to="m2", task="stage", pose=[1.0, 2.0, 0.5],
               via=[[0.0, 1.0, 0.5], [0.5, 1.5, 0.5]]),
    Assignment(**h("coordinator", 1), to="m1", task="hold"),
    Chain(**h("coordinator", 0), head="m1", order=["m1", "m2", "m3"]),
    Chain(**h("coordinator", 9), head="m1", links=[("m2", "m1"), ("m3", "m2")],
          order=["m1", "m2", "m3"]),
]


@pytest.mark.parametrize("msg", HONEST, ids=lambda m: type(m).__name__)
def test_what_an_honest_process_sends_passes(msg):
    C.check(msg, B)


def big_text() -> str:
    return "x" * (C.MAX_TEXT + 1)


REJECTED: list[tuple[str, Header, str]] = [
    # header: the run's steps and times, known senders
    ("tick beyond the run", Tick(**h("coordinator", 201)), C.STEP_RANGE),
    ("tick 10^9", Tick(**h("coordinator", 10**9)), C.STEP_RANGE),
    ("state 2^63", state(step=2**63), C.STEP_RANGE),
    ("time not step x period", Tick(**h("coordinator", 3, 0.2)), C.SIM_TIME),
    ("huge time", Tick(**h("coordinator", 3, 1e300)), C.SIM_TIME),
    ("unknown sender", Telemetry(**h("m9", 1)), C.UNKNOWN_ID),
    # the states a tick carries: each checked as a state, of an earlier step, one per module
    ("tick carrying a state of its own step", Tick(**h("coordinator", 4), states=[state()]),
     C.FUTURE),
    ("tick carrying a state ahead", Tick(**h("coordinator", 4), states=[state(step=9)]),
     C.FUTURE),
    ("tick carrying two states of a module",
     Tick(**h("coordinator", 6), states=[state(step=4), state(step=5)]), C.INCONSISTENT),
    ("tick carrying a state at 1e308",
     Tick(**h("coordinator", 6), states=[state(q=[1e308, 0, 0, 0])]), C.OUT_OF_WORLD),
    ("tick carrying an unknown module's state",
     Tick(**h("coordinator", 6), states=[state().model_copy(update={"module": "m9"})]),
     C.UNKNOWN_ID),
    ("tick carrying a state of the coordinator's",
     Tick(**h("coordinator", 6), states=[state().model_copy(update={"module": "coordinator"})]),
     C.UNKNOWN_ID),
    ("tick carrying a state of the recorder's",
     Tick(**h("coordinator", 6), states=[state().model_copy(update={"module": "recorder"})]),
     C.UNKNOWN_ID),
    ("status carrying a state of the coordinator's among the others",
     Status(**h("m2", 6), others=[state().model_copy(update={"module": "coordinator"})]),
     C.UNKNOWN_ID),
    ("resume giving a module the recorder's state",
     Resume(**h("coordinator", 6), to="m2",
            state=state().model_copy(update={"module": "recorder"})), C.UNKNOWN_ID),
    ("tick carrying a state of step 2^63",
     Tick(**h("coordinator", 6), states=[state(step=2**63)]), C.STEP_RANGE),
    # states
    ("unknown leader", state(leader="zzz"), C.UNKNOWN_ID),
    ("unknown docked_to", state(phase="docked", docked_to="zzz"), C.UNKNOWN_ID),
    ("leads itself", state(leader="m2"), C.SELF_REFERENCE),
    ("docked to itself", state(phase="docked", docked_to="m2"), C.SELF_REFERENCE),
    ("docked to nobody", state(phase="docked"), C.INCONSISTENT),
    ("idle but docked", state(phase="idle", leader=None, docked_to="m1"), C.INCONSISTENT),
    ("docking to nobody", state(leader=None), C.INCONSISTENT),
    ("NaN q", state(q=[math.nan, 0.2, 0, 0]), C.NON_FINITE),
    ("inf q", state(q=[-1, math.inf, 0, 0]), C.NON_FINITE),
    ("1e308 q", state(q=[1e308, -1e308, 0, 0]), C.OUT_OF_WORLD),
    ("beyond reach of its start", state(step=4, q=[-1 + 0.07, 0.2, 0, 0]), C.OUT_OF_WORLD),
    ("heading of 10^7 rad", state(q=[-1, 0.2, 1e7, 0]), C.OUT_OF_WORLD),
    ("body folded past its stop", state(q=[-1, 0.2, 0, 1.2]), C.OUT_OF_WORLD),
    # telemetry
    ("NaN target frame", Telemetry(**h("m2", 1), truth=TruthView(target_frame=[0, math.nan, 0])),
     C.NON_FINITE),
    ("target frame off the world", Telemetry(**h("m2", 1), truth=TruthView(
        target_frame=[1e6, 0, 0])), C.OUT_OF_WORLD),
    ("e of 1e308", Telemetry(**h("m2", 1), truth=TruthView(e=1e308)), C.OUT_OF_RANGE),
    ("infinite e", Telemetry(**h("m2", 1), truth=TruthView(e=math.inf)), C.OUT_OF_RANGE),
    ("bearing of 4 rad", Telemetry(**h("m2", 1), robot=RobotView(bearings=[0, 4.0, 0])),
     C.OUT_OF_RANGE),
    ("estimate of 1e12", Telemetry(**h("m2", 1), robot=RobotView(estimate=[1e12, 0, 0, 0])),
     C.OUT_OF_RANGE),
    ("huge command", Telemetry(**h("m2", 1), robot=RobotView(v=-1e300)), C.OUT_OF_RANGE),
    ("another controller", Telemetry(**h("m2", 1), robot=RobotView(controller="evil")),
     C.INCONSISTENT),
    # events
    ("a coordinator event of no kind", Event(**h("coordinator", 1), kind="explode"),
     C.INCONSISTENT),
    ("a module saying done", Event(**h("m2", 1), kind="done", data=RESULT), C.INCONSISTENT),
    ("a novel of a text", Event(**h("m2", 1), kind="started", text=big_text()),
     C.OUT_OF_RANGE),
    ("done without a result", Event(**h("coordinator", 7), kind="done"), C.INCONSISTENT),
    ("done at another step", Event(**h("coordinator", 3), kind="done", data=RESULT),
     C.INCONSISTENT),
    ("done with a stranger", Event(**h("coordinator", 7), kind="done", data={
        **RESULT, "chain": ["m1", "zzz"]}), C.UNKNOWN_ID),
    ("done with a stranger's collision", Event(**h("coordinator", 7), kind="done", data={
        **RESULT, "collisions": [{**COLLISION, "b": "zzz"}]}), C.UNKNOWN_ID),
    ("a collision without a record", Event(**h("coordinator", 2), kind="collision"),
     C.INCONSISTENT),
    ("a collision with a stranger", Event(**h("coordinator", 2), kind="collision",
                                          data={**COLLISION, "a": "zzz"}), C.UNKNOWN_ID),
    ("a module colliding with itself", Event(**h("coordinator", 2), kind="collision",
                                             data={**COLLISION, "b": "m2"}), C.SELF_REFERENCE),
    ("a collision nowhere", Event(**h("coordinator", 2), kind="collision",
                                  data={**COLLISION, "where": [0.1, math.nan]}), C.NON_FINITE),
    ("a module reporting a collision", Event(**h("m2", 2), kind="collision", data=COLLISION),
     C.INCONSISTENT),
    ("a phase without a record", Event(**h("coordinator", 2), kind="phase",
                                       data={"kind": "split"}), C.INCONSISTENT),
    # assignments
    ("a motion going nowhere", Motion(**h("m2", 5), q=[-0.99, 0.21, 0.4, 0.2],
                                      rear=[math.inf, 0.0]), C.OUT_OF_RANGE),
    ("a motion from far away", Motion(**h("m2", 5), q=[900.0, 0.3, 0.4, 0.2], rear=[0.1, 0.0]),
     C.OUT_OF_WORLD),
    ("a follow without a leader", Assignment(**h("coordinator", 1), to="m2", task="follow"),
     C.INCONSISTENT),
    ("a drive without its phase", Assignment(**h("coordinator", 1), to="m2", task="drive",
                                             leader="m1"), C.INCONSISTENT),
    ("a drive of no drive phase", Assignment(**h("coordinator", 1), to="m2", task="drive",
                                             leader="m1", drive=0), C.INCONSISTENT),
    ("a back-out without its speed", Assignment(**h("coordinator", 1), to="m2", task="undock",
                                                leader="m1", distance=0.3), C.INCONSISTENT),
    ("a dock that backs out", Assignment(**h("coordinator", 1), to="m2", task="dock",
                                         leader="m1", distance=0.3, speed=0.1),
     C.INCONSISTENT),
    ("to a stranger", Assignment(**h("coordinator", 1), to="m9", task="idle"), C.UNKNOWN_ID),
    ("dock to a stranger", Assignment(**h("coordinator", 1), to="m3", task="dock",
                                      leader="zzz"), C.UNKNOWN_ID),
    ("dock to itself", Assignment(**h("coordinator", 1), to="m2", task="dock", leader="m2"),
     C.SELF_REFERENCE),
    ("dock to nobody", Assignment(**h("coordinator", 1), to="m2", task="dock"), C.INCONSISTENT),
    ("hold with a leader", Assignment(**h("coordinator", 1), to="m2", task="hold",
                                      leader="m1"), C.INCONSISTENT),
    ("a dock by way of via-points", Assignment(**h("coordinator", 1), to="m2", task="dock",
                                               leader="m1", via=[[1.0, 2.0, 0.5]]),
     C.INCONSISTENT),
    ("a via-point far away", Assignment(**h("coordinator", 1), to="m2", task="stage",
                                        pose=[1.0, 2.0, 0.5], via=[[900.0, 2.0, 0.5]]),
     C.OUT_OF_WORLD),
    ("a via-point nowhere", Assignment(**h("coordinator", 1), to="m2", task="stage",
                                       pose=[1.0, 2.0, 0.5], via=[[math.nan, 2.0, 0.5]]),
     C.NON_FINITE),
    # chains
    ("a stranger heads", Chain(**h("coordinator", 0), head="zzz"), C.UNKNOWN_ID),
    ("a stranger in the order", Chain(**h("coordinator", 0), order=["m1", "q"]), C.UNKNOWN_ID),
    ("listed twice", Chain(**h("coordinator", 0), order=["m1", "m2", "m1"]), C.INCONSISTENT),
    ("head not first", Chain(**h("coordinator", 0), head="m2", order=["m1", "m2"]),
     C.INCONSISTENT),
    ("linked to itself", Chain(**h("coordinator", 0), links=[("m2", "m2")]), C.SELF_REFERENCE),
    ("link against the order", Chain(**h("coordinator", 0), head="m1", links=[("m3", "m1")],
                                     order=["m1", "m2", "m3"]), C.INCONSISTENT),
    ("follower linked twice", Chain(**h("coordinator", 0), links=[("m2", "m1"), ("m2", "m3")]),
     C.INCONSISTENT),
]


@pytest.mark.parametrize(("name", "msg", "expected"), REJECTED, ids=[r[0] for r in REJECTED])
def test_each_rule_rejects_with_its_kind(name, msg, expected):
    assert kind(C.check, msg, B) == expected


def test_a_plain_clients_json_numbers_are_checked_too():
    """What encode() never sends but a plain zenoh client can: NaN and Infinity tokens, and
    integers past 64 bits."""
    base = {**h("m1", 2), "phase": "holding"}
    for q, expected in [("[NaN, 0, 0, 0]", C.NON_FINITE), ("[0, Infinity, 0, 0]", C.NON_FINITE),
                        ("[1e400, 0, 0, 0]", C.NON_FINITE)]:
        raw = json.dumps(base)[:-1] + f', "q": {q}}}'
        assert kind(C.checked, KS.state("m1"), raw, B) == expected
    raw = json.dumps({**h("coordinator", 0), "step": 2**64})
    assert kind(C.checked, KS.clock, raw, B) == C.STEP_RANGE
    assert kind(C.checked, KS.clock, b"{}", B) == MALFORMED


# ---------------------------------------------------------------------------------------------
# the receiver's clock


def test_only_the_next_tick_is_stepped():
    assert kind(C.check_tick, 0, -1) is None
    assert kind(C.check_tick, 5, 4) is None
    assert kind(C.check_tick, 4, 4) == C.STALE
    assert kind(C.check_tick, 2, 4) == C.STALE
    assert kind(C.check_tick, 6, 4) == C.FUTURE
    assert kind(C.check_tick, 1, -1) == C.FUTURE  # the first tick is step 0
    assert kind(C.check_tick, 10**9, 4) == C.FUTURE


def test_nothing_more_than_one_step_ahead_of_the_clock():
    assert kind(C.check_not_ahead, state(step=5), 4) is None
    assert kind(C.check_not_ahead, state(step=0), -1) is None
    assert kind(C.check_not_ahead, state(step=6), 4) == C.FUTURE
    assert kind(C.check_not_ahead, Tick(**h("coordinator", 1)), -1) == C.FUTURE


# ---------------------------------------------------------------------------------------------
# motion


def test_motion_is_bounded_by_the_top_speed_and_joint_rate():
    step = 0.3 * 0.05  # m per step at v_max
    prev = state(step=4, q=[-1.0, 0.2, 0.0, 0.0])
    ok = state(step=5, q=[-1.0 + step, 0.2, 0.3, 0.05])
    assert kind(C.check_motion, prev, ok, B) is None
    assert kind(C.check_motion, prev, state(step=7, q=[-1.0, 0.2 + 3 * step, 0, 0]), B) is None
    assert kind(C.check_motion, prev, state(step=5, q=[-1.0 + 1.1 * step, 0.2, 0, 0]),
                B) == C.IMPLAUSIBLE
    assert kind(C.check_motion, prev, state(step=5, q=[-1.0, 0.2, 0, 0.06]), B) == C.IMPLAUSIBLE
    assert kind(C.check_motion, prev, state(step=4, q=[-1.0, 0.2, 0, 0]), B) == C.STALE
    # no previous state: from the start, at step 0
    assert kind(C.check_motion, None, state(step=0, q=[-1.0, 0.2, 0.0, 0.0]), B) is None
    assert kind(C.check_motion, None, state(step=0, q=[-0.99, 0.2, 0.0, 0.0]), B) == C.IMPLAUSIBLE


def test_a_forged_dock_far_from_the_truth_is_implausible():
    from artpark_core.kinematics import docking_target

    lead = np.asarray(CONFIG.module("m1").q0())
    target = docking_target(lead, CONFIG.robot, CONFIG.robot)
    forged = state(step=5, q=[float(target[0]), float(target[1]), float(target[2]), 0.0],
                   phase="docked", docked_to="m1")
    assert kind(C.check, forged, B) == C.OUT_OF_WORLD  # 0.6 m in 0.25 s from its start
    prev = state(step=120, q=[-0.9, 0.1, 0.0, 0.0])
    late = forged.model_copy(update={"step": 121, "sim_time": 121 * 0.05})
    assert kind(C.check, late, B) is None  # reachable from the start by then ...
    assert kind(C.check_motion, prev, late, B) == C.IMPLAUSIBLE  # ... not from where it was


@pytest.mark.parametrize("u", [(0.3, 1.0), (-0.3, -1.0), (5.0, 9.0), (0.3, 0.0)])
def test_an_honest_plant_at_its_limits_passes_every_check(u):
    """The bounds are exact for the plant (P moves at |v|): full speed, full joint rate, into
    the joint stop, for the whole run, never rejected."""
    plant = Plant(CONFIG.robot_for("m3"), np.asarray(CONFIG.module("m3").q0()))
    prev = None
    for k in range(B.max_steps + 1):
        s = state("m3", k, q=[float(c) for c in plant.q], phase="idle", leader=None)
        C.check(s, B)
        C.check_motion(prev, s, B)
        prev = s
        for _ in range(CONFIG.sim.substeps):
            plant.step(np.array(u), CONFIG.sim.dt)


# ---------------------------------------------------------------------------------------------
# garbage in bulk: a rule may reject, never crash


def random_message(rng: random.Random) -> tuple[str, str]:
    """A key and a JSON payload with plausible and absurd values mixed."""
    ids = ["m1", "m2", "m3", "zzz", "coordinator"]
    nums = [0, 1, -1, 0.05, 1e308, -1e308, float("nan"), float("inf"), 2**63, 10**9, 3.5]
    step = rng.choice([0, 1, 5, 200, 201, 10**9, 2**63])
    t = rng.choice([step * 0.05, 0.0, 1e308, 0.1])
    m = rng.choice(ids[:4])

    def a_state(of: str) -> dict:
        return {**h(of, rng.choice([0, 1, step]), rng.choice([0.0, 0.05, t])),
                "q": [rng.choice(nums) for _ in range(4)],
                "phase": rng.choice(["idle", "docking", "docked", "holding"]),
                "leader": rng.choice([None, *ids[:4]]), "docked_to": rng.choice([None, *ids[:4]])}

    anyone = [*ids, "recorder"]  # inside a tick or a status a state may name anyone
    kind_ = rng.randrange(8)
    if kind_ == 0:
        key, body = KS.clock, {**h("coordinator", step, t),
                               "states": [a_state(rng.choice(anyone))
                                          for _ in range(rng.randrange(3))]}
    elif kind_ == 1:
        key, body = KS.state(m), a_state(m)
        body["step"], body["sim_time"] = step, t
    elif kind_ == 6:
        key = KS.status(m)
        body = {**h(m, step, t), "state": rng.choice([None, a_state(rng.choice(anyone))]),
                "others": [a_state(rng.choice(anyone)) for _ in range(rng.randrange(3))]}
    elif kind_ == 7:
        key = KS.resume(m)
        body = {**h("coordinator", step, t), "to": m,
                "state": rng.choice([None, a_state(rng.choice(anyone))])}
    elif kind_ == 2:
        key = KS.telemetry(m)
        body = {**h(m, step, t), "truth": {"target_frame": [rng.choice(nums) for _ in range(3)],
                                           "e": rng.choice(nums)},
                "robot": {"bearings": [rng.choice(nums) for _ in range(3)],
                          "v": rng.choice(nums), "controller": rng.choice(["", "docking", "x"])}}
    elif kind_ == 3:
        key = KS.assign(m)
        body = {**h("coordinator", step, t), "to": m, "task": rng.choice(["idle", "dock", "hold"]),
                "leader": rng.choice([None, *ids[:4]])}
    elif kind_ == 4:
        key = KS.chain
        body = {**h("coordinator", step, t), "head": rng.choice([None, *ids[:4]]),
                "links": [[rng.choice(ids[:4]), rng.choice(ids[:4])]],
                "order": rng.sample(ids[:4], rng.randrange(4))}
    else:
        key = KS.coordinator_event
        body = {**h("coordinator", step, t), "kind": rng.choice(["done", "joined", "x"]),
                "data": rng.choice([{}, RESULT, {**RESULT, "steps": step + 1}])}
    return key, json.dumps(body)


def test_thousands_of_random_messages_are_rejected_or_sensible_never_a_crash():
    rng = random.Random(7)
    drops = DropCounter(None)
    passed = 0
    for _ in range(3000):
        key, raw = random_message(rng)
        try:
            msg = C.checked(key, raw, B)
        except Rejected as exc:
            drops.reject(key, exc)
            continue
        passed += 1
        assert 0 <= msg.step <= B.max_steps
        if isinstance(msg, ModuleState):
            assert all(math.isfinite(c) for c in msg.q)
            assert {msg.leader, msg.docked_to} <= {None, *B.modules} - {msg.module}
        if isinstance(msg, Assignment):
            assert msg.leader in {None, *B.modules} - {msg.to}
        if isinstance(msg, Tick | Status):
            carried = msg.states if isinstance(msg, Tick) else [*msg.others, msg.state]
            assert {st.module for st in carried if st is not None} <= B.modules
    assert passed > 0 and drops.count == 3000 - passed
    assert len(drops.kinds) >= 8  # the rules above, most of them hit



def test_a_leaders_motion_starts_where_the_leader_can_be():
    """check_motion on a leader's motion (it moves its follower) has its q within reach of the
    leader's last state, as a state must; its rear axle's motion is not bounded (a command
    that the plants clip)."""
    prev = state("m1", step=39, q=[0.5, 0.2, 0.1, 0.0], phase="docked", leader=None,
                 docked_to="m2")

    def motion(rear: list[float], q: list[float] | None = None, step: int = 40) -> Motion:
        return Motion(**h("m1", step), q=q or [0.5, 0.2, 0.1, 0.0], rear=rear)

    assert kind(C.check_motion, prev, motion([0.3, -0.4]), B) is None
    assert kind(C.check_motion, prev, motion([0.25, 3.6]), B) is None  # (seen in 32 modules)
    assert kind(C.check_motion, prev, motion([0.1, 0.0], q=[0.51, 0.2, 0.1, 0.0]), B) is None
    assert kind(C.check_motion, prev, motion([0.1, 0.0], q=[0.52, 0.2, 0.1, 0.0]),
                B) == C.IMPLAUSIBLE  # P 2 cm from its last state in one step (at most 1.5)
    assert kind(C.check_motion, prev, motion([0.1, 0.0], q=[0.5, 0.2, 0.1, 0.06]),
                B) == C.IMPLAUSIBLE  # the joint 0.06 rad in one step (at most 0.05)
    assert kind(C.check_motion, prev, motion([0.1, 0.0], step=39), B) == C.STALE
    assert kind(C.check_motion, None, motion([0.1, 0.0], q=[0.0, 0.0, 0.1, 0.0], step=1),
                B) is None  # nothing heard of it yet: from its start
