"""The payloads of the swarm's bus: pydantic models, JSON on the wire (NaN ↔ null).

Every message carries the :class:`Header` — its sender's swarm and id, the step and the sim time
it belongs to — and travels on one key of :mod:`artpark_protocol.keys`; :func:`decode` checks
that the payload fits the key (model, swarm, sender, addressee). Words: an :class:`Assignment`
gives a module a **task** (idle, dock, hold, stage, undock, drive, follow); a
:class:`ModuleState` reports its **phase**, what it is doing about it (idle, docking, docked,
holding, staging, waiting, undocking, driving).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainSerializer,
    ValidationError,
    WrapValidator,
)

from artpark_protocol import keys
from artpark_protocol.ids import COORDINATOR, ID_PATTERN, MAX_MODULES

# ---------------------------------------------------------------------------------------------
# NaN-tolerant floats: NaN <-> JSON null


def _nan_in(value: Any, handler: Any) -> float:
    if value is None:
        return math.nan
    return handler(value)


def _nan_out(value: float) -> float | None:
    return None if isinstance(value, float) and not math.isfinite(value) else value


FloatNaN = Annotated[
    float, WrapValidator(_nan_in), PlainSerializer(_nan_out, return_type=float | None)
]
"""A float that may be NaN (or ±inf); encoded as JSON null, decoded from null as NaN."""

Task = Literal["idle", "dock", "hold", "stage", "undock", "drive", "follow"]
"""What the coordinator asks of a module: stand still, dock to a leader, hold still (head),
drive to a pose and wait there (a staging pose near its slot until its leader stands, in
parallel assembly; a goal of a disperse phase), open the latch to its leader (and back out),
drive as part of the assembled chain (the head along the phase's path, a follower after its
leader), ride docked behind its leader while its part's first module docks (assembly in
parts)."""


def rides(task: Task | None, docked: bool) -> bool:
    """Whether a module with this task moves as a link of a chain: ``drive`` (the head or a
    follower), or ``follow`` while ``docked`` (towed)."""
    return task == "drive" or (task == "follow" and docked)


Phase = Literal["idle", "docking", "docked", "holding", "staging", "waiting", "undocking",
                "driving"]
"""What a module is doing: nothing, docking, docked (attached), holding (the head), driving to
a pose (staging), standing there (waiting), backing out of a link (undocking), the head
driving the chain (driving; its followers stay docked)."""

Id = Annotated[str, Field(pattern=ID_PATTERN)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ---------------------------------------------------------------------------------------------
# the records of a run: its ledger (carried by the chain message) and the parts of its result


class FinalPose(_Strict):
    """A module's pose at the end of a run (truth): P [m], ψ wrapped to (−π, π] (the plant's
    heading is continuous: a module that turned about twice ends 4π from where it began), φ."""

    x: FloatNaN
    y: FloatNaN
    psi: FloatNaN
    phi: FloatNaN


class ModuleResult(_Strict):
    """One module at the end of a run (truth)."""

    final: FinalPose
    docked_to: Id | None = None
    dock_time: float | None = None
    front_coupler: list[FloatNaN]
    rear_coupler: list[FloatNaN]


class DockRecord(_Strict):
    """A docking the coordinator confirmed on the truth."""

    follower: Id
    leader: Id
    sim_time: float
    position_error: float
    """[m]"""
    heading_error_deg: float


class FaultRecord(_Strict):
    """A module that left, stalled, was missing or claimed a docking the truth denies."""

    module: Id
    sim_time: float
    kind: str


class CollisionRecord(_Strict):
    """Two modules' bodies overlapping, measured on the truth (DESIGN §4, contact): recorded
    when the pair was not in contact at the previous step."""

    a: Id
    b: Id
    sim_time: float
    depth: float
    """[m] penetration depth (the deepest of their body pairs)"""
    where: list[float]
    """[m] [x, y] world, the centroid of the overlap"""


class ReplanRecord(_Strict):
    """The chain planned again: when, why (``left``, ``stalled``, ``rejoined``), whose loss or
    return, the new order (head first)."""
    sim_time: float
    cause: str
    module: Id
    order: list[Id]


class ResumeRecord(_Strict):
    """A restarted coordinator took the run over: the last step the swarm had made, the step
    it resumed at, how long [wall s] the swarm stood without it."""
    last_step: int
    step: int
    gap: float


class DriveRecord(_Strict):
    """How a drive phase went, on the truth: the off-tracking of the last rear axle (its
    largest distance from the head's path) [m], the largest gap between two couplers that
    should meet [m] (and that as the drive began), the largest velocity of an axle across its
    body [m/s] (from successive states), and the least margin of a joint to its limit [deg]
    (None: no limit)."""

    off_tracking: float = 0.0
    max_gap: float = 0.0
    start_gap: float = 0.0
    """[m] the largest gap as the drive began (what the docks left)"""
    max_lateral_velocity: float = 0.0
    joint_margin_deg: float | None = None


class PhaseRecord(_Strict):
    """One phase of a scenario: its kind, when it started and ended [sim s] (None: not yet),
    whether it did what it set out to (None: not over), the docks confirmed and the
    collisions recorded within it, and why it ended."""

    index: int = Field(ge=0)
    kind: str
    start: float
    end: float | None = None
    ok: bool | None = None
    docks: int = 0
    collisions: int = 0
    reason: str = ""
    drive: DriveRecord | None = None
    """a drive phase: how it went"""


class Ledger(_Strict):
    """The run's records so far: what the chain message carries (so that a restarted
    coordinator can take the run over from the swarm) and the result reports."""

    docks: list[DockRecord] = Field(default_factory=list)
    faults: list[FaultRecord] = Field(default_factory=list)
    collisions: list[CollisionRecord] = Field(default_factory=list)
    """each new contact between two modules, in time order"""
    lost: list[Id] = Field(default_factory=list)
    """modules gone (left or stalled, not back): planned around, or waited for"""
    replans: list[ReplanRecord] = Field(default_factory=list)
    resumes: list[ResumeRecord] = Field(default_factory=list)
    """each time a restarted coordinator took the run over"""
    phases: list[PhaseRecord] = Field(default_factory=list, max_length=1000)
    """the scenario's phases begun so far"""




# ---------------------------------------------------------------------------------------------
# messages


class Header(_Strict):
    """Common header: sender's swarm and id (``coordinator`` for the coordinator), step, time."""

    swarm: Id
    module: Id
    step: int = Field(ge=0)
    sim_time: float = Field(ge=0, allow_inf_nan=False)


class Progress(Header):
    """Recorder → coordinator, at every tick it takes: ``step`` is that tick's — every
    message of the steps before it is in the recording (handed to Rerun, on disk with the
    next flush). The coordinator holds the clock while the recorder lags too far behind
    (``supervision.recorder_lag``), so a killed recorder loses a bounded span."""


class ModuleState(Header):
    """Module → all, once per step: its truth and what it is doing.

    ``q`` [x, y, psi, phi] in the world at ``sim_time`` (the state the step starts from).
    """

    q: Annotated[list[float], Field(min_length=4, max_length=4)]
    phase: Phase
    leader: Id | None = None
    docked_to: Id | None = None


def chain_ahead(leader: str | None, states: Mapping[str, ModuleState]) -> list[str]:
    """The modules ahead of a follower of ``leader`` (None: none), nearest first, all the way to
    the head, as their last ``states`` say (a loop in them ends the walk)."""
    ahead: list[str] = []
    m = leader
    while m is not None and m not in ahead:
        ahead.append(m)
        st = states.get(m)
        m = st.docked_to if st is not None else None
    return ahead


class Tick(Header):
    """Coordinator → all: start step ``step`` at ``sim_time``.

    ``states``: the latest state of every module the coordinator has counted (checked and
    passed by its gate, DESIGN §5), at most one each, in the config's order — in lockstep
    exactly the states of step ``step`` − 1 of every live module, and a lost module's last.
    This is how a module hears of the others: one message a step instead of one from each,
    and always the same states whatever order the bus delivers them in (the run is
    deterministic by construction)."""

    states: Annotated[list[ModuleState], Field(max_length=MAX_MODULES)] = Field(
        default_factory=list)


class TruthView(_Strict):
    """The world side's view of a docking module (the truth: for analysis, never for control).

    ``target_frame`` [x, y, heading] (world) offered by the leader; e, θ1, θ2 of the truth in
    that frame (DESIGN §2); ``phi`` the body angle; ``heading_error`` the truth's heading in
    the frame, wrapped [rad]; ``coupler_angle`` the pin's angle while the chain drives.
    """

    target_frame: Annotated[list[float], Field(min_length=3, max_length=3)] | None = None
    e: FloatNaN = math.nan
    theta1: FloatNaN = math.nan
    theta2: FloatNaN = math.nan
    phi: FloatNaN = math.nan
    heading_error: FloatNaN = math.nan
    coupler_angle: FloatNaN = math.nan
    """β [rad] while the chain drives: the leader's rear heading minus this front heading"""


class RobotView(_Strict):
    """The robot side's view: what its sensors gave it and what it made of them.

    ``bearings`` (3,) [rad], NaN for a beacon not seen; ``estimate`` [x, y, psi, phi] in the
    target frame; ``v``, ``omega`` the command; ``progress`` the controller's own measure of
    what is left (:meth:`artpark_core.controllers.Controller.progress`); ``resection_quality``
    the geometry of this step's resection; ``position_std`` the estimator's claimed position
    error [m].
    """

    controller: str = ""
    bearings: Annotated[list[FloatNaN], Field(min_length=3, max_length=3)] | None = None
    estimate: Annotated[list[FloatNaN], Field(min_length=4, max_length=4)] | None = None
    v: FloatNaN = math.nan
    omega: FloatNaN = math.nan
    progress: FloatNaN = math.nan
    resection_quality: FloatNaN = math.nan
    position_std: FloatNaN = math.nan
    avoiding: bool = False
    """the safety filter changed the controller's command this step"""
    clearance: FloatNaN = math.nan
    """[m] the smallest clearance between its covers and a neighbour's (beyond the margin)"""


class Motion(Header):
    """Module → its follower, each step while the chain drives, or while it docks towing its
    part and while it is towed (published before it moves): its
    state ``q`` at the step's start and how its rear axle moves during the step, ``rear`` =
    [speed along the rear heading, rear heading rate] (:mod:`artpark_core.chain_model`).

    ``rear`` None: the module made this step without a motion for its follower — the head of a
    part that latched, towing no longer — so a follower waiting for one stands at once. Sent
    the step it stops, and served from its history (``modules.chain_link``) for the steps after:
    a follower waits for a leader that is there but late (a hung process, stalled and
    restarted) until it hears which."""

    q: Annotated[list[float], Field(min_length=4, max_length=4)]
    rear: Annotated[list[float], Field(min_length=2, max_length=2)] | None


class Telemetry(Header):
    """Module → recorder, launcher: the step seen from the world side and from the robot side."""

    truth: TruthView = Field(default_factory=TruthView)
    robot: RobotView = Field(default_factory=RobotView)


class Event(Header):
    """Something happened. Coordinator kinds: joined, assigned, docked, fault, left, timeout,
    collision (``data`` a :class:`CollisionRecord`), done (``done`` carries the run's
    :class:`RunResult` in ``data``); module kinds: started, assigned, docked, dropped,
    stopped."""

    kind: str
    text: str = ""
    data: dict[str, Any] = Field(default_factory=dict)

    @property
    def ends_run(self) -> bool:
        """The coordinator's ``done``: the run is over."""
        return self.module == COORDINATOR and self.kind == "done"


MAX_VIA = 4
"""Via-points an assignment may carry."""


class Assignment(Header):
    """Coordinator → module ``to``: its task, and the leader to dock to (task ``dock``) or to
    wait for (task ``stage``, with the staging ``pose`` [x, y, heading] in the world).
    ``rank``: its priority when two modules block each other (lower goes first;
    :mod:`artpark_core.avoidance`)."""

    to: Id
    task: Task
    leader: Id | None = None
    pose: Annotated[list[float], Field(min_length=3, max_length=3)] | None = None
    via: Annotated[list[Annotated[list[float], Field(min_length=3, max_length=3)]],
                   Field(max_length=MAX_VIA)] = Field(default_factory=list)
    """stage: via-points [x, y, heading] (world) to pass, in order, on the way to ``pose``"""
    rank: int = Field(0, ge=0, le=1_000_000)
    distance: float | None = Field(None, ge=0, le=100, allow_inf_nan=False)
    """undock: how far [m] to back straight out once the latch opens (None: stand)"""
    speed: float | None = Field(None, gt=0, le=10, allow_inf_nan=False)
    """undock: at what speed [m/s] to back out"""
    drive: int | None = Field(None, ge=0, le=1000)
    """drive: the scenario phase (its index in the config) whose path the chain drives"""


class Chain(Header, Ledger):
    """Coordinator → all: the planned order (head first) and the links confirmed so far — and
    the run's ledger (its docks, faults, collisions, losses and re-plans), which every module
    keeps so that a restarted coordinator can take the run over from the swarm."""

    head: Id | None = None
    links: list[tuple[Id, Id]] = Field(default_factory=list)
    """(follower, leader), in chain order"""
    order: list[Id] = Field(default_factory=list)


class Resume(Header):
    """Coordinator → module ``to``, the reply to its query on start (a restarted module): its
    last state as the coordinator has it, its assignment and the plan."""

    to: Id
    state: ModuleState | None = None
    assignment: Assignment | None = None
    order: list[Id] = Field(default_factory=list)


class Status(Header):
    """Module → coordinator, the reply to a restarted coordinator's query: its last published
    state, its assignment, the last chain message it heard (the ledger) and the step since
    which it is docked."""

    state: ModuleState | None = None
    assignment: Assignment | None = None
    chain: Chain | None = None
    docked_since: int | None = None
    others: list[ModuleState] = Field(default_factory=list, max_length=64)
    """the latest state it holds of every other module (a module restarted while the
    coordinator was gone has none of its own to give)"""
    hub_lost_for: float | None = Field(None, ge=0, allow_inf_nan=False)
    """[wall s] how long it has been without a coordinator, or was the last time it lost one
    (None: it never did)"""


Message = (Tick | ModuleState | Telemetry | Motion | Event | Assignment | Chain | Resume
           | Status)

MODEL_OF_TOPIC: dict[str, type[Header]] = {
    keys.CLOCK: Tick,
    keys.STATE: ModuleState,
    keys.TELEMETRY: Telemetry,
    keys.MOTION: Motion,
    keys.HISTORY: Motion,
    keys.MODULE_EVENT: Event,
    keys.COORDINATOR_EVENT: Event,
    keys.ASSIGN: Assignment,
    keys.CHAIN: Chain,
    keys.RESUME: Resume,
    keys.STATUS: Status,
    keys.PROGRESS: Progress,
}
"""The payload model of each topic that carries one (liveliness tokens carry none)."""


# ---------------------------------------------------------------------------------------------
# the result of a run (the data of the coordinator's ``done`` event)


class RunResult(Ledger):
    """What the coordinator knows at the end of a run (its ledger, and more); the summary is
    built from it alone."""

    assembled: bool
    reason: str
    ok: bool = False
    """every phase did what it set out to (one assemble phase: assembled)"""
    chain: list[Id] = Field(default_factory=list)
    """confirmed so far, head first"""
    order: list[Id] = Field(default_factory=list)
    """the plan, head first"""
    steps: int = 0
    sim_time: float = 0.0
    modules: dict[str, ModuleResult] = Field(default_factory=dict)
    dropped: int = 0
    """bus messages the coordinator dropped"""
    loop_wall_time: float | None = None
    error: str | None = None


# ---------------------------------------------------------------------------------------------
# wire format

FOREIGN = "foreign"
"""Drop kind: a key outside the swarm's key space, or one that carries no payload."""
MALFORMED = "malformed"
"""Drop kind: not JSON, or JSON that does not validate against the key's model."""
MISADDRESSED = "misaddressed"
"""Drop kind: a header that disagrees with its key (swarm, sender, addressee)."""


class Rejected(ValueError):
    """A bus message that is dropped; ``kind`` is one word naming the rule it broke (a process
    logs the first drop of each kind and counts the rest, :class:`~artpark_protocol.runtime.
    DropCounter`)."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.kind = kind


def kind_of(exc: ValueError) -> str:
    """The drop kind of a :class:`Rejected` (:data:`MALFORMED` for any other ValueError)."""
    return exc.kind if isinstance(exc, Rejected) else MALFORMED


def encode(model: BaseModel) -> bytes:
    """A message as JSON bytes (NaN → null)."""
    return model.model_dump_json().encode()


def decode(key: str, payload: bytes | bytearray | memoryview | str) -> Header:
    """The message on ``key``; :class:`Rejected` (a ValueError) for a key outside the key space
    or without a payload (:data:`FOREIGN`), invalid JSON or a payload that does not validate
    against the key's model (:data:`MALFORMED`), or one whose header disagrees with the key
    (another swarm, a sender that may not publish there, an assignment addressed to another
    module: :data:`MISADDRESSED`).

    This checks the shape only; what the message means is checked against the run's config by
    :mod:`artpark_protocol.checks`."""
    try:
        k = keys.parse_key(key)
    except ValueError as exc:
        raise Rejected(FOREIGN, str(exc)) from None
    model = MODEL_OF_TOPIC.get(k.topic)
    if model is None:
        raise Rejected(FOREIGN, f"{key}: carries no payload")
    raw = payload if isinstance(payload, str) else bytes(payload)
    try:
        msg = model.model_validate_json(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "payload"
        raise Rejected(MALFORMED, f"{key}: {where}: {first['msg']}") from None
    if msg.swarm != k.swarm:
        raise Rejected(MISADDRESSED, f"{key}: payload from swarm {msg.swarm!r}")
    if msg.module != k.sender:
        raise Rejected(MISADDRESSED, f"{key}: payload from {msg.module!r}, expected {k.sender!r}")
    if isinstance(msg, Assignment | Resume) and msg.to != k.member:
        raise Rejected(MISADDRESSED, f"{key}: {k.topic} to {msg.to!r} on {k.member!r}'s key")
    return msg

