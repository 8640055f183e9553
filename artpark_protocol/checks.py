"""What a well-formed message must also *mean* before a process acts on it.

:func:`~artpark_protocol.messages.decode` checks the shape of a payload and that it fits its key.
Anyone on the bus can still send a well-formed message that makes no sense: an assignment to a
leader that does not exist, a tick a billion steps ahead, a state a kilometre from where the
module can be. Every process checks what it receives against the run's config with
:func:`check` (stateless) and against its own clock and memory with :func:`check_tick`,
:func:`check_not_ahead` and :func:`check_motion`; a message that breaks a rule raises
:class:`~artpark_protocol.messages.Rejected` with a one-word ``kind``, and is counted, logged once
per kind and dropped (:class:`~artpark_protocol.runtime.DropCounter`).

Rules (all from the config, :class:`Bounds`):

========================  =========================================================================
kind                      rule
========================  =========================================================================
``unknown_id``            every module id (sender, ``leader``, ``docked_to``, ``to``, chain ids, a
                          run result's ids) is one of the config's modules
``self_reference``        no module leads or is docked to itself; no chain link (m, m)
``step_range``            0 ≤ ``step`` ≤ ``sim.max_steps``
``sim_time``              ``sim_time`` = ``step`` × ``sim.control_period`` (to rounding)
``non_finite``            a pose (``q``, a target frame) is finite
``out_of_world``          P within reach of the module's start (its top speed × ``sim_time``),
                          a target frame within the world (:attr:`Bounds.world`), ψ within
                          :data:`ANGLE_BOUND`, φ within the joint stop (π without one)
``out_of_range``          telemetry numbers are NaN (unknown) or within :data:`TELEMETRY_BOUND`,
                          bearings within [−π, π]; texts within :data:`MAX_TEXT`
``inconsistent``          fields agree: ``docked`` ⇔ ``docked_to``, ``docking`` has a leader, a
                          ``dock`` task has a leader and no other task has one, event kinds are
                          those of their sender, ``done`` carries a valid result of its step,
                          ``collision`` a valid record (its ``where`` a finite [x, y]),
                          a chain's links follow its order, the controller is the config's,
                          a tick carries one state of a module at most (each checked as a
                          state)
``stale_step``            a tick at or before the last one the receiver stepped
``future_step``           a tick more than one step ahead of the last one stepped; any other
                          message more than one step ahead of the receiver's clock; a state
                          carried by a tick not of an earlier step
``implausible_motion``    P moved farther than the module's top speed allows since its last
                          accepted state (φ: its top joint rate); a leader's motion likewise for
                          its q
========================  =========================================================================

Speeds: a module's top speed is its ``limits.v_max``; a module without one is trusted up to
:data:`UNLIMITED_SPEED`. P's speed is exactly |v| (eqs 1–2), so these bounds hold for every honest
run; :data:`MOTION_SLACK` absorbs rounding.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from pydantic import ValidationError

from artpark_protocol.config import SwarmConfig
from artpark_protocol.ids import COORDINATOR, RECORDER
from artpark_protocol.messages import (
    MISADDRESSED,
    Assignment,
    Chain,
    CollisionRecord,
    Event,
    Header,
    ModuleState,
    Motion,
    PhaseRecord,
    Progress,
    Rejected,
    Resume,
    RunResult,
    Status,
    Telemetry,
    Tick,
    decode,
)

UNKNOWN_ID = "unknown_id"
SELF_REFERENCE = "self_reference"
STEP_RANGE = "step_range"
SIM_TIME = "sim_time"
NON_FINITE = "non_finite"
OUT_OF_WORLD = "out_of_world"
OUT_OF_RANGE = "out_of_range"
INCONSISTENT = "inconsistent"
STALE = "stale_step"
FUTURE = "future_step"
IMPLAUSIBLE = "implausible_motion"
CONTRADICTORY = "contradictory"
"""Kind of an assignment a module refuses because it contradicts its own state (it is docked);
raised by the module itself (:meth:`modules.robot.RobotSide.assign`)."""

UNLIMITED_SPEED = 100.0
"""[m/s] the top speed assumed for a module whose ``limits.v_max`` is null."""
WORLD_MARGIN = 10.0
"""[m] the world: the modules' start bounding box grown by the farthest any module can drive in
``sim.duration``, plus this."""
ANGLE_BOUND = 1e6
"""[rad] bound on a continuous (unwrapped) angle: heading ψ, target frame heading."""
TELEMETRY_BOUND = 1e9
"""bound on every telemetry number that is not NaN (estimates, commands, qualities, ...)."""
MAX_TEXT = 2000
"""[characters] longest event text."""
MOTION_SLACK = (1e-2, 1e-6)
"""(relative, absolute [m or rad]) slack on every reach and motion bound."""
TIME_TOLERANCE = 1e-9
"""[s] per second of sim time: how far ``sim_time`` may be from ``step`` × period."""

COORDINATOR_EVENTS = frozenset({"joined", "left", "assigned", "docked", "fault", "timeout",
                                "collision", "replan", "rejoined", "resumed", "phase", "split",
                                "undocked", "drive", "done"})
MODULE_EVENTS = frozenset({"started", "assigned", "docked", "undocked", "dropped", "stopped",
                           "resumed", "hub"})


@dataclass(frozen=True)
class Bounds:
    """What a message of this run may say, derived once from its config (:meth:`of`)."""

    swarm: str
    modules: frozenset[str]
    period: float
    max_steps: int
    controller: str
    start: dict[str, tuple[float, float]]
    """each module's start P (x, y)"""
    speed: dict[str, float]
    """each module's top speed [m/s]"""
    joint_rate: dict[str, float | None]
    """each module's top |φ̇| [rad/s] (None: no limit)"""
    phi_max: dict[str, float]
    """each module's joint stop |φ| [rad] (π without one)"""
    world: tuple[float, float, float, float]
    """(x_min, y_min, x_max, y_max) [m]"""
    drives: frozenset[int] = frozenset()
    """the indices of the scenario's drive phases"""

    @classmethod
    def of(cls, config: SwarmConfig) -> Bounds:
        ids = config.module_ids
        robots = {m: config.robot_for(m) for m in ids}
        speed = {m: r.limits.v_max if r.limits.v_max is not None else UNLIMITED_SPEED
                 for m, r in robots.items()}
        start = {m.id: (m.x, m.y) for m in config.modules}
        reach = max(speed.values()) * config.sim.duration + WORLD_MARGIN
        xs, ys = [p[0] for p in start.values()], [p[1] for p in start.values()]
        return cls(
            swarm=config.swarm, modules=frozenset(ids), period=config.sim.control_period,
            max_steps=config.sim.max_steps, controller=config.controller.name, start=start,
            speed=speed,
            joint_rate={m: r.limits.omega_max for m, r in robots.items()},
            phi_max={m: r.limits.phi_max if r.limits.phi_max is not None else math.pi
                     for m, r in robots.items()},
            world=(min(xs) - reach, min(ys) - reach, max(xs) + reach, max(ys) + reach),
            drives=frozenset(j for j, p in enumerate(config.scenario or []) if p.kind == "drive"),
        )

    def in_world(self, x: float, y: float) -> bool:
        x0, y0, x1, y1 = self.world
        return x0 <= x <= x1 and y0 <= y <= y1


def _slack(bound: float) -> float:
    rel, absolute = MOTION_SLACK
    return bound * (1 + rel) + absolute


# ---------------------------------------------------------------------------------------------
# stateless: a message against the config


def check(msg: Header, b: Bounds) -> None:
    """Rejected unless ``msg`` (already decoded) makes sense in the run of ``b``."""
    _header(msg, b)
    if isinstance(msg, ModuleState):
        _state(msg, b)
    elif isinstance(msg, Telemetry):
        _telemetry(msg, b)
    elif isinstance(msg, Motion):
        _pose(msg.q, b, msg.module, msg.sim_time, msg)
        for value in msg.rear or ():
            if not math.isfinite(value) or abs(value) > TELEMETRY_BOUND:
                raise Rejected(OUT_OF_RANGE, f"{_who(msg)}: rear motion {msg.rear} not finite "
                                             f"within ±{TELEMETRY_BOUND:g}")
    elif isinstance(msg, Event):
        _event(msg, b)
    elif isinstance(msg, Assignment):
        _assignment(msg, b)
    elif isinstance(msg, Chain):
        _chain(msg, b)
    elif isinstance(msg, Resume | Status):
        _resume(msg, b)
    elif isinstance(msg, Tick):
        _tick(msg, b)
    elif not isinstance(msg, Progress):
        raise Rejected(INCONSISTENT, f"no rules for a {type(msg).__name__}")


def checked(key: str, payload: bytes | bytearray | memoryview | str, b: Bounds) -> Header:
    """:func:`~artpark_protocol.messages.decode` then :func:`check`: the message, or Rejected."""
    msg = decode(key, payload)
    check(msg, b)
    return msg


def _who(msg: Header) -> str:
    return f"{type(msg).__name__} from {msg.module} (step {msg.step})"


def _known(ids: Iterable[str | None], b: Bounds, what: str, msg: Header) -> None:
    for m in ids:
        if m is not None and m not in b.modules:
            raise Rejected(UNKNOWN_ID, f"{_who(msg)}: {what} {m!r} is not a module of the run")


def _header(msg: Header, b: Bounds) -> None:
    if msg.step > b.max_steps:
        raise Rejected(STEP_RANGE, f"{_who(msg)}: step beyond the run's {b.max_steps}")
    expected = msg.step * b.period
    if abs(msg.sim_time - expected) > TIME_TOLERANCE * max(1.0, expected):
        raise Rejected(SIM_TIME, f"{_who(msg)}: sim_time {msg.sim_time!r} is not step x "
                                 f"{b.period} = {expected!r}")
    if msg.module not in (COORDINATOR, RECORDER):
        _known([msg.module], b, "sender", msg)


def _pose(q: Sequence[float], b: Bounds, module: str, t: float, msg: Header) -> None:
    """q = [x, y, ψ, φ] of ``module`` at sim time ``t``."""
    isfinite = math.isfinite
    if not (isfinite(q[0]) and isfinite(q[1]) and isfinite(q[2]) and isfinite(q[3])):
        raise Rejected(NON_FINITE, f"{_who(msg)}: q {list(q)} is not finite")
    x0, y0 = b.start[module]
    reach = _slack(b.speed[module] * t)
    if math.hypot(q[0] - x0, q[1] - y0) > reach:
        raise Rejected(OUT_OF_WORLD, f"{_who(msg)}: P ({q[0]:.6g}, {q[1]:.6g}) is more than "
                                     f"{reach:.6g} m from its start at t = {t:.6g} s")
    if abs(q[2]) > ANGLE_BOUND:
        raise Rejected(OUT_OF_WORLD, f"{_who(msg)}: heading {q[2]:.6g} rad")
    if abs(q[3]) > _slack(b.phi_max[module]):
        raise Rejected(OUT_OF_WORLD, f"{_who(msg)}: body angle {q[3]:.6g} rad beyond the "
                                     f"joint stop {b.phi_max[module]:.6g}")


def _state(msg: ModuleState, b: Bounds) -> None:
    me = msg.module
    # (a state on its own key comes from a module; one inside a tick or a status may name
    # anyone, the coordinator and the recorder too, whom the header lets pass)
    _known([me, msg.leader, msg.docked_to], b, "module, leader or docked_to", msg)
    if me in (msg.leader, msg.docked_to):
        raise Rejected(SELF_REFERENCE, f"{_who(msg)}: leader {msg.leader!r}, docked_to "
                                       f"{msg.docked_to!r}: itself")
    if (msg.phase == "docked" and msg.docked_to is None) or (
            msg.docked_to is not None and msg.phase not in ("docked", "driving")):
        raise Rejected(INCONSISTENT, f"{_who(msg)}: phase {msg.phase} with docked_to "
                                     f"{msg.docked_to!r}")
    if msg.phase == "docking" and msg.leader is None:
        raise Rejected(INCONSISTENT, f"{_who(msg)}: {msg.phase} without a leader")
    _pose(msg.q, b, me, msg.sim_time, msg)


def _tick(msg: Tick, b: Bounds) -> None:
    """The states a Tick carries: each a state that makes sense, of a step before the tick's,
    one per module at most."""
    seen: set[str] = set()
    for st in msg.states:
        _header(st, b)
        _state(st, b)
        if st.step >= msg.step:
            raise Rejected(FUTURE, f"{_who(msg)}: carries a state of step {st.step}")
        if st.module in seen:
            raise Rejected(INCONSISTENT, f"{_who(msg)}: two states of {st.module}")
        seen.add(st.module)


def _number(value: float, bound: float, what: str, msg: Header) -> None:
    """NaN (unknown) or finite within ±bound."""
    if not math.isnan(value) and not abs(value) <= bound:
        raise Rejected(OUT_OF_RANGE, f"{_who(msg)}: {what} {value!r} beyond ±{bound:g}")


def _world_pose(f: Sequence[float], what: str, b: Bounds, msg: Header) -> None:
    """A pose [x, y, heading] in the world: finite, inside the world's bounds."""
    if not all(math.isfinite(c) for c in f):
        raise Rejected(NON_FINITE, f"{_who(msg)}: {what} {list(f)} is not finite")
    if not b.in_world(f[0], f[1]) or abs(f[2]) > ANGLE_BOUND:
        raise Rejected(OUT_OF_WORLD, f"{_who(msg)}: {what} {list(f)} outside the world")


def _telemetry(msg: Telemetry, b: Bounds) -> None:
    tr, rb = msg.truth, msg.robot
    if tr.target_frame is not None:
        _world_pose(tr.target_frame, "target frame", b, msg)
    for name in ("e", "theta1", "theta2", "phi", "heading_error", "coupler_angle"):
        _number(getattr(tr, name), TELEMETRY_BOUND, f"truth.{name}", msg)
    if rb.controller not in ("", b.controller):
        raise Rejected(INCONSISTENT, f"{_who(msg)}: controller {rb.controller[:40]!r}, "
                                     f"the run's is {b.controller!r}")
    for value in rb.bearings or ():
        _number(value, math.pi + 1e-9, "a bearing", msg)
    for value in rb.estimate or ():
        _number(value, TELEMETRY_BOUND, "an estimate", msg)
    for name in ("v", "omega", "progress", "resection_quality", "position_std"):
        _number(getattr(rb, name), TELEMETRY_BOUND, f"robot.{name}", msg)


def _event(msg: Event, b: Bounds) -> None:
    kinds = COORDINATOR_EVENTS if msg.module == COORDINATOR else MODULE_EVENTS
    if msg.kind not in kinds:
        raise Rejected(INCONSISTENT, f"{_who(msg)}: event kind {msg.kind[:40]!r} is not one of "
                                     f"its sender's")
    if len(msg.text) > MAX_TEXT:
        raise Rejected(OUT_OF_RANGE, f"{_who(msg)}: text of {len(msg.text)} characters")
    if msg.ends_run:
        _done(msg, b)
    if msg.module == COORDINATOR and msg.kind == "collision":
        _collision(msg, b)
    if msg.module == COORDINATOR and msg.kind == "phase":
        try:
            PhaseRecord.model_validate(msg.data)
        except ValidationError:
            raise Rejected(INCONSISTENT, f"{_who(msg)}: phase without a valid record") from None


def _collision(msg: Event, b: Bounds) -> None:
    """A ``collision`` event carries a :class:`CollisionRecord` of two distinct modules."""
    try:
        c = CollisionRecord.model_validate(msg.data)
    except ValidationError:
        raise Rejected(INCONSISTENT, f"{_who(msg)}: collision without a valid record") from None
    _known([c.a, c.b], b, "collision id", msg)
    if c.a == c.b:
        raise Rejected(SELF_REFERENCE, f"{_who(msg)}: {c.a} collides with itself")
    if len(c.where) != 2 or not all(math.isfinite(v) for v in (*c.where, c.depth)):
        raise Rejected(NON_FINITE, f"{_who(msg)}: collision point or depth not finite 2-D")


def _done(msg: Event, b: Bounds) -> None:
    """The ``done`` event carries the run's result, published at step max(steps − 1, 0)."""
    try:
        r = RunResult.model_validate(msg.data)
    except ValidationError:
        raise Rejected(INCONSISTENT, f"{_who(msg)}: done without a valid run result") from None
    if msg.step != max(r.steps - 1, 0):
        raise Rejected(INCONSISTENT, f"{_who(msg)}: done at step {msg.step} for a run of "
                                     f"{r.steps} steps")
    faulty = [f.module for f in r.faults if f.module != RECORDER]
    _known([*r.chain, *r.order, *r.modules, *(d.follower for d in r.docks),
            *(d.leader for d in r.docks), *faulty, *(c.a for c in r.collisions),
            *(c.b for c in r.collisions)], b, "result id", msg)


def _assignment(msg: Assignment, b: Bounds) -> None:
    _known([msg.to, msg.leader], b, "addressee or leader", msg)
    if msg.leader == msg.to:
        raise Rejected(SELF_REFERENCE, f"{_who(msg)}: {msg.to} to dock to itself")
    if (msg.task == "drive") != (msg.drive is not None):
        raise Rejected(INCONSISTENT, f"{_who(msg)}: task {msg.task} with drive {msg.drive!r}")
    if msg.drive is not None and msg.drive not in b.drives:
        raise Rejected(INCONSISTENT, f"{_who(msg)}: phase {msg.drive} is not a drive of the "
                                     f"run's scenario")
    if msg.task in ("dock", "undock", "follow") and msg.leader is None or (
            msg.task not in ("dock", "stage", "undock", "drive", "follow")
            and msg.leader is not None):
        raise Rejected(INCONSISTENT, f"{_who(msg)}: task {msg.task} with leader {msg.leader!r}")
    if msg.task != "undock" and (msg.distance is not None or msg.speed is not None):
        raise Rejected(INCONSISTENT, f"{_who(msg)}: task {msg.task} with a back-out")
    if (msg.distance is None) != (msg.speed is None):
        raise Rejected(INCONSISTENT, f"{_who(msg)}: a back-out needs both distance and speed")
    if (msg.task == "stage") != (msg.pose is not None):
        raise Rejected(INCONSISTENT, f"{_who(msg)}: task {msg.task} with pose {msg.pose!r}")
    if msg.pose is not None:
        _world_pose(msg.pose, "staging pose", b, msg)
    if msg.via and msg.task != "stage":
        raise Rejected(INCONSISTENT, f"{_who(msg)}: task {msg.task} with via-points")
    for via in msg.via:
        _world_pose(via, "via-point", b, msg)


def _chain(msg: Chain, b: Bounds) -> None:
    _known([msg.head, *msg.order, *(m for link in msg.links for m in link)], b, "chain id",
           msg)
    if len(set(msg.order)) != len(msg.order):
        raise Rejected(INCONSISTENT, f"{_who(msg)}: order {msg.order} lists a module twice")
    if msg.order and msg.head is not None and msg.order[0] != msg.head:
        raise Rejected(INCONSISTENT, f"{_who(msg)}: head {msg.head} is not first in the order")
    pairs = set(zip(msg.order[1:], msg.order, strict=False))
    for f, lead in msg.links:
        if f == lead:
            raise Rejected(SELF_REFERENCE, f"{_who(msg)}: link {f} -> {lead}")
        if msg.order and (f, lead) not in pairs:
            raise Rejected(INCONSISTENT, f"{_who(msg)}: link {f} -> {lead} is not in the order")
    if len({f for f, _ in msg.links}) != len(msg.links):
        raise Rejected(INCONSISTENT, f"{_who(msg)}: a follower linked twice")


def _resume(msg: Resume | Status, b: Bounds) -> None:
    """A resume reply (coordinator → a restarted module) or a status reply (module → a
    restarted coordinator): what it carries makes sense on its own and is about its module."""
    me = msg.to if isinstance(msg, Resume) else msg.module
    _known([me], b, "module", msg)
    inner: list[Header] = [m for m in (msg.state, msg.assignment) if m is not None]
    if isinstance(msg, Status):
        inner += [*([msg.chain] if msg.chain is not None else []), *msg.others]
    for m in inner:
        check(m, b)
        if m.step > msg.step:
            raise Rejected(INCONSISTENT, f"{_who(msg)}: carries a message of a later step")
    if msg.state is not None and msg.state.module != me:
        raise Rejected(MISADDRESSED, f"{_who(msg)}: the state of {msg.state.module}, not {me}")
    if msg.assignment is not None and msg.assignment.to != me:
        raise Rejected(MISADDRESSED, f"{_who(msg)}: an assignment to {msg.assignment.to}")
    if isinstance(msg, Resume):
        _known(msg.order, b, "order id", msg)


# ---------------------------------------------------------------------------------------------
# stateful: a message against the receiver's clock and memory


def check_tick(step: int, last: int) -> None:
    """Tick ``step`` for a receiver that last stepped ``last`` (−1: none yet): only the next
    step is taken (:data:`STALE` at or before ``last``, :data:`FUTURE` beyond ``last`` + 1)."""
    if step <= last:
        raise Rejected(STALE, f"tick {step} after step {last} (already stepped)")
    if step > last + 1:
        raise Rejected(FUTURE, f"tick {step} after step {last}: more than one step ahead")


def check_not_ahead(msg: Header, clock: int, ahead: int = 1) -> None:
    """:data:`FUTURE` for a message more than ``ahead`` steps past the receiver's ``clock``
    (the last step it stepped or saw ticked, −1 before the first)."""
    if msg.step > clock + ahead:
        raise Rejected(FUTURE, f"{_who(msg)}: more than {ahead} step(s) ahead of step {clock}")


def check_motion(prev: ModuleState | None, new: ModuleState | Motion, b: Bounds) -> None:
    """:data:`IMPLAUSIBLE` unless module ``new.module`` can get from ``prev`` (its last accepted
    state; None: its start at step 0) to ``new`` (a state, or a motion's q): P at most its top
    speed × the time between, φ at most its top joint rate × that time. :data:`STALE` for a
    ``new`` not after ``prev``.

    A leader's motion, which moves its follower, is checked so for its q only: its rear axle's
    motion is the leader's command before its plant clips it, which honest chains do take
    beyond what the limits allow (a towed module asks of its joint what the pin demands; 32
    modules: a rear heading rate of 3.6 rad/s against 3.4 that v_max, ω_max, φ_max give), and
    whatever it asks of the follower, the follower's own plant clips to the follower's limits."""
    m = new.module
    if prev is None:
        p0, phi0, step0 = b.start[m], None, 0
    else:
        p0, phi0, step0 = (prev.q[0], prev.q[1]), prev.q[3], prev.step
    if prev is not None and new.step <= step0:
        raise Rejected(STALE, f"{_who(new)}: not after its accepted state of step {step0}")
    dt = (new.step - step0) * b.period
    reach = _slack(b.speed[m] * dt)
    moved = math.hypot(new.q[0] - p0[0], new.q[1] - p0[1])
    if moved > reach:
        raise Rejected(IMPLAUSIBLE, f"{_who(new)}: P moved {moved:.6g} m in {dt:.6g} s "
                                    f"(at most {reach:.6g} m)")
    rate = b.joint_rate[m]
    if phi0 is not None and rate is not None and abs(new.q[3] - phi0) > _slack(rate * dt):
        raise Rejected(IMPLAUSIBLE, f"{_who(new)}: body angle moved {new.q[3] - phi0:.6g} rad "
                                    f"in {dt:.6g} s")
