"""Swarm configuration files (``configs/*.yaml``): pydantic v2 models, every level
``extra="forbid"``, and :func:`load_config` turning every mistake into one
:class:`~artpark_protocol.errors.UserError` line ``FILE: field.path: message``.

The robot's section is validated against :class:`artpark_core.robot.RobotParams` itself (a
dataclass that checks its own invariants), so its fields and limits have one home.

Units: metres, seconds; angles in degrees where the field name says ``_deg`` (as in
:class:`artpark_core.robot.Limits`), radians everywhere else (messages, summaries).

Every number must be finite (``.inf`` and ``.nan`` are refused, with the field named), and the
sizes of a run are bounded before anything starts (:data:`WORLD_BOUND`, :data:`MAX_STEPS`,
:data:`MAX_SUBSTEPS`, :data:`MAX_WAIT`, :data:`REALTIME_RANGE`, :data:`MAX_MODULES`,
:data:`MAX_CONFIG_BYTES`): a config that passes ``validate`` is one every process can run.
"""

from __future__ import annotations

import math
import os
import re
import stat
from dataclasses import asdict
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)

from artpark_core.avoidance import AvoidanceSettings
from artpark_core.chain_model import Infeasible, check_drive
from artpark_core.controllers import make_controller
from artpark_core.estimation import DEFAULT_ESTIMATOR, ESTIMATORS
from artpark_core.kinematics import slot_poses
from artpark_core.robot import ParamError, RobotParams
from artpark_core.scatter import ScatterError, check_scatter, scatter_poses
from artpark_protocol.errors import UserError
from artpark_protocol.ids import ID_PATTERN, MAX_MODULES, RESERVED

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

WORLD_BOUND = 1e4
"""|x|, |y| of every module's start [m]. Far beyond any swarm on a floor, and small enough that
double precision stays at ~1e-12 m and Rerun's float32 positions at ~1 mm."""
MAX_STEPS = 10_000_000
"""Swarm steps in one run (sim.duration / sim.control_period): enough to cross the world
(2e4 m at 0.3 m/s in 0.05 s steps is 1.3e6 steps); the recording takes ~1 kB per module-step."""
MAX_SUBSTEPS = 10_000
"""Plant steps per swarm step (sim.control_period / sim.dt)."""
MAX_WAIT = 86_400.0
"""Any wall-clock timeout [s]: one day. Zenoh takes the connect timeout in whole milliseconds
(a u64); one day keeps every timer a plain number."""
REALTIME_RANGE = (1e-3, 1e3)
"""sim.realtime is 0 (lockstep) or in this range (F x wall clock)."""
MAX_CONFIG_BYTES = 1 << 20
"""A config file is read only up to this size (the shipped ones are ~1 kB)."""

ZENOH_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial",
                   "vsock")
"""The link protocols of zenoh endpoints ``proto/address[?metadata][#config]``."""
_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
"""Those whose address is HOST:PORT."""
_ENDPOINT_RE = re.compile(r"^(?P<proto>[a-z0-9-]+)/(?P<addr>[^?#\s]+)(\?[^#\s]*)?(#\S*)?$")
_HOST_RE = re.compile(r"^(\[[0-9A-Fa-f:.%A-Za-z]+\]|[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?)$")


def check_endpoint(ep: str, *, any_port: bool = False) -> str:
    """``ep`` if it is a zenoh endpoint ``proto/address`` (HOST:PORT for IP protocols, port
    1-65535, or 0 with ``any_port``: a listener on any free port); ValueError otherwise."""
    m = _ENDPOINT_RE.match(ep)
    if m is None:
        raise ValueError(f"endpoint {ep!r} is not of the form proto/address, e.g. "
                         f"{DEFAULT_ENDPOINT}")
    proto, addr = m["proto"], m["addr"]
    if proto not in ZENOH_PROTOCOLS:
        raise ValueError(f"endpoint {ep!r}: unknown protocol {proto!r} (one of "
                         f"{', '.join(ZENOH_PROTOCOLS)})")
    if proto in _IP_PROTOCOLS:
        host, colon, port = addr.rpartition(":")
        low = 0 if any_port else 1
        if not colon or not _HOST_RE.match(host) or not port.isdigit() or not (
                low <= int(port) <= 65535):
            raise ValueError(f"endpoint {ep!r}: the address must be HOST:PORT with a port "
                             f"{low}-65535, e.g. {DEFAULT_ENDPOINT}")
    return ep


def endpoint_port(ep: str) -> int | None:
    """The port of an IP endpoint (None for other protocols)."""
    m = _ENDPOINT_RE.match(ep)
    if m is None or m["proto"] not in _IP_PROTOCOLS:
        return None
    port = m["addr"].rpartition(":")[2]
    return int(port) if port.isdigit() else None


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class TlsSettings(_Strict):
    """TLS for ``tls/HOST:PORT`` endpoints (runs across hosts): every member checks the hub's
    certificate against the CA; the hub presents its certificate. Paths relative to the config
    file."""

    root_ca_certificate: Path = Field(description="the CA that signed the hub's certificate")
    listen_certificate: Path | None = Field(
        None, description="the hub's certificate (PEM; its names must include the endpoint's host)")
    listen_private_key: Path | None = Field(None, description="the hub's private key (PEM)")

    @model_validator(mode="after")
    def _pair(self) -> TlsSettings:
        if (self.listen_certificate is None) != (self.listen_private_key is None):
            raise ValueError("listen_certificate and listen_private_key go together")
        return self


class ZenohSettings(_Strict):
    """Zenoh session settings (topology: :mod:`artpark_protocol.transport`).

    The coordinator is the hub: a router listening on ``listen``. Other processes open in
    ``mode`` and connect to ``connect`` (empty: the hub's ``listen`` endpoints).
    """

    mode: Literal["client", "peer"] = Field(
        "client", description="mode of non-hub processes: client (routed by the hub) or peer"
    )
    listen: list[str] = Field(
        default_factory=lambda: [DEFAULT_ENDPOINT], min_length=1,
        description="endpoints the coordinator (hub) listens on",
    )
    connect: list[str] = Field(
        default_factory=list, description="endpoints other processes connect to (default: listen)"
    )
    peer_listen: list[str] = Field(
        default_factory=lambda: ["tcp/127.0.0.1:0"],
        description="with mode peer: where each non-hub process listens (port 0: any free)",
    )
    json5: Path | None = Field(
        None, description="native zenoh json5 file used as the base config (relative: to this file)"
    )
    connect_timeout: float = Field(
        10.0, ge=1e-3, le=MAX_WAIT,
        description="seconds a process waits for the hub before giving up",
    )
    credentials: Path | None = Field(
        None, description="this process's credentials file (user, password); 'up' sets it for "
                          "each process it starts and writes one for each external module"
    )
    dictionary: Path | None = Field(
        None, description="the hub's file of every member's user:password (set by 'up')"
    )
    tls: TlsSettings | None = Field(None, description="TLS for tls/ endpoints")

    @field_validator("listen", "peer_listen")
    @classmethod
    def _listen_endpoints(cls, eps: list[str]) -> list[str]:
        return [check_endpoint(ep, any_port=True) for ep in eps]

    @field_validator("connect")
    @classmethod
    def _connect_endpoints(cls, eps: list[str]) -> list[str]:
        return [check_endpoint(ep) for ep in eps]

    @model_validator(mode="after")
    def _reachable(self) -> ZenohSettings:
        if not self.connect:
            for ep in self.listen:
                if endpoint_port(ep) == 0:
                    raise ParamError("listen", f"{ep}: port 0 (any free port) needs "
                                               "zenoh.connect: the others connect to listen")
        return self


class SimSettings(_Strict):
    """Simulated time. One swarm step (one Tick) is one control period; within it each plant
    integrates ``control_period / dt`` RK4 steps of ``dt`` with the command held."""

    dt: float = Field(0.01, gt=0, description="plant integration step [s]")
    control_period: float = Field(0.05, gt=0, description="controller period = swarm step [s]")
    duration: float = Field(120.0, gt=0, description="limit of simulated time [s]")
    seed: int = Field(0, ge=0, description="seed of every random generator")
    realtime: float = Field(
        0.0, ge=0, description="0: lockstep, as fast as possible; F > 0: F x wall clock "
                               f"({REALTIME_RANGE[0]:g} to {REALTIME_RANGE[1]:g})"
    )
    step_timeout: float = Field(
        2.0, gt=0, le=MAX_WAIT,
        description="wall seconds the coordinator waits for a step's states; a module still "
                    "silent then is stalled (lost, and re-planned around)"
    )
    join_timeout: float = Field(
        30.0, gt=0, le=MAX_WAIT,
        description="wall seconds the coordinator waits for every member to join",
    )

    @model_validator(mode="after")
    def _period_is_multiple_of_dt(self) -> SimSettings:
        lo, hi = REALTIME_RANGE
        if self.realtime != 0 and not lo <= self.realtime <= hi:
            raise ParamError("realtime", f"must be 0 (lockstep) or within {lo:g} to {hi:g}, "
                                         f"got {self.realtime:g}")
        n = self.control_period / self.dt
        if n > MAX_SUBSTEPS:
            raise ParamError("dt", f"control_period / dt = {n:.3g} plant steps per swarm step; "
                                   f"at most {MAX_SUBSTEPS}")
        if n < 1 - 1e-9 or abs(n - round(n)) > 1e-6:
            raise ValueError(
                f"control_period ({self.control_period}) must be a whole multiple of dt "
                f"({self.dt})"
            )
        if self.duration < self.control_period:
            raise ValueError("duration must be at least one control_period")
        steps = self.duration / self.control_period
        if steps > MAX_STEPS:
            raise ParamError("duration", f"{self.duration:g} s is {steps:.3g} steps of "
                                         f"control_period {self.control_period:g} s; at most "
                                         f"{MAX_STEPS:,} steps")
        return self

    @property
    def substeps(self) -> int:
        """Plant steps per swarm step."""
        return int(round(self.control_period / self.dt))

    @property
    def max_steps(self) -> int:
        """Swarm steps within ``duration``."""
        return int(math.floor(self.duration / self.control_period + 1e-9))


class ControllerSettings(_Strict):
    """Which parking controller every module runs (artpark_core.controllers registry)."""

    name: str = Field("docking", description="registered controller name")
    gains: list[float] | None = Field(None, description="controller gains (None: its defaults)")


class PerceptionSettings(_Strict):
    """How a module perceives its target."""

    feedback: Literal["truth", "beacons"] = Field(
        "beacons", description="truth: the exact state; beacons: bearings -> estimator"
    )
    estimator: str | None = Field(
        None, description="registered estimator (None: the default, ekf)"
    )
    sigma_deg: float = Field(0.0, ge=0, le=45, description="bearing noise std [deg]")
    max_range: float | None = Field(
        None, gt=0, description="beacons farther than this are not seen (NaN bearing) [m]"
    )
    occlusion: bool = Field(
        True, description="a beacon whose line of sight from the camera (P) crosses another "
                          "module's body is not seen (NaN bearing); the observer's and the "
                          "leader's own bodies never hide it"
    )

    def estimator_name(self) -> str:
        """The estimator actually used."""
        return self.estimator if self.estimator is not None else DEFAULT_ESTIMATOR


class ModuleSpec(_Strict):
    """One module and its initial state (x, y of P; front heading ψ; body angle φ)."""

    id: str = Field(pattern=ID_PATTERN, description="module id (a plain key chunk)")
    x: float = Field(ge=-WORLD_BOUND, le=WORLD_BOUND, description="initial x of P [m]")
    y: float = Field(ge=-WORLD_BOUND, le=WORLD_BOUND, description="initial y of P [m]")
    psi_deg: float = Field(0.0, ge=-360, le=360, description="initial heading ψ [deg]")
    phi_deg: float = Field(0.0, gt=-180, lt=180, description="initial body angle φ [deg]")
    robot: dict[str, Any] = Field(
        default_factory=dict, description="overrides of the robot defaults for this module"
    )
    external: bool = Field(
        False, description="started elsewhere (artpark-swarm module CONFIG --id ID); "
                           "'up' does not start it but waits for it to join"
    )

    def q0(self) -> list[float]:
        """Initial state [x, y, ψ, φ] (radians)."""
        return [self.x, self.y, math.radians(self.psi_deg), math.radians(self.phi_deg)]


class StagingSettings(_Strict):
    """A follower's staging pose (parallel assembly): its slot in the final chain moved
    ``back`` along the slot's heading and ``side`` to one side, alternating sides along the
    chain so that neighbours' approach corridors stay clear, and turned ``toe_deg`` towards
    the chain's line. The defaults put it inside the docking controller's straight-in cone
    (DESIGN §5): from there a follower docks without a manoeuvre."""

    back: float = Field(1.1, gt=0, le=5, description="behind the slot [m]")
    side: float = Field(0.3, ge=0, le=5, description="beside the slot, alternating [m]")
    toe_deg: float = Field(25.0, ge=0, le=60, description="turned towards the chain's line "
                                                         "[deg]")
    reached: float = Field(0.05, gt=0, le=1, description="close enough to the staging pose [m]")
    reached_deg: float = Field(30.0, gt=0, le=180, description="and turned to within this of "
                                                               "its heading [deg]")


MAX_SCATTER_AREA = 1000.0
"""[m] the longest side of a scatter's area (a swarm of at most 64 modules on a floor)."""


def _check_area(area: tuple[float, float]) -> tuple[float, float]:
    for side in area:
        if not 0 < side <= MAX_SCATTER_AREA:
            raise ValueError(f"each side must be > 0 and at most {MAX_SCATTER_AREA:g} m, "
                             f"got {side:g}")
    return area


Area = Annotated[tuple[float, float], AfterValidator(_check_area)]
"""[width, height] [m] of a rectangle on the floor: each side > 0 and at most
:data:`MAX_SCATTER_AREA`."""


class ScatterSettings(_Strict):
    """Random start poses instead of a module list (:mod:`artpark_core.scatter`): ``n`` modules
    m1..mN with their P points uniform in ``area`` (centred at the origin), headings uniform,
    φ = 0, every two P points at least ``min_separation`` apart (rejection sampling), drawn from
    ``seed``. Expanded into the module list when the config loads."""

    n: int = Field(ge=2, le=MAX_MODULES, description=f"number of modules, 2 to {MAX_MODULES}")
    area: Area = Field(
        description="[width, height] of the rectangle (centred at the origin) the P points are "
                    f"drawn in [m], each > 0 and at most {MAX_SCATTER_AREA:g}")
    min_separation: float = Field(
        1.0, gt=0, description="least distance between two modules' P points [m]; must exceed "
                               "twice the farthest point of a module from P (0.5 m with the "
                               "default robot) so that no two modules touch at the start")
    seed: int = Field(0, ge=0, description="seed of the scatter's random generator (sim.seed "
                                           "seeds the noise of the run)")

    def module_specs(self, robot: RobotParams) -> list[dict[str, Any]]:
        """The modules m1..mN as module-list entries; ScatterError when they cannot be placed."""
        import numpy as np

        w, h = self.area
        poses = scatter_poses(self.n, w, h, self.min_separation,
                              np.random.default_rng(self.seed), robot)
        return [{"id": f"m{i + 1}", "x": round(float(x), 4), "y": round(float(y), 4),
                 "psi_deg": round(math.degrees(float(psi)), 2), "phi_deg": 0.0}
                for i, (x, y, psi) in enumerate(poses)]


class ModulesScatter(_Strict):
    """``modules: {scatter: {...}}``: the modules drawn at random."""

    scatter: ScatterSettings = Field(description="random start poses, expanded into m1..mN")


def expand_scatter(modules: Any, robot: Any) -> list[dict[str, Any]]:
    """The module list a ``modules: {scatter: ...}`` section stands for (``robot``: the
    config's raw robot section); ValueError ``modules.scatter.FIELD: ...`` or ``robot.FIELD:
    ...`` naming what is wrong."""
    try:
        spec = ModulesScatter.model_validate(modules)
    except ValidationError as exc:
        raise ValueError(f"modules.{first_error(exc)}") from None
    params = robot_section(robot)
    try:
        return spec.scatter.module_specs(params)
    except ScatterError as exc:
        raise ValueError(f"modules.scatter.{exc.field}: {exc.message}") from None


def expand_start(start: Any, robot: Any) -> list[dict[str, Any]]:
    """The module list a ``start: {chain: ...}`` section stands for (``robot``: the config's
    raw robot section); ValueError ``start.FIELD: ...`` naming what is wrong."""
    try:
        spec = StartSettings.model_validate(start)
    except ValidationError as exc:
        raise ValueError(f"start.{first_error(exc)}") from None
    return spec.module_specs(robot_section(robot))


def robot_section(robot: Any) -> RobotParams:
    """The robot defaults of a config's raw ``robot`` section (None: the defaults); ValueError
    ``robot.FIELD: ...`` naming what is wrong."""
    try:
        return ROBOT_ADAPTER.validate_python(robot if robot is not None else {})
    except ValidationError as exc:
        raise ValueError(f"robot.{first_error(exc)}") from None


def _laid_by(modules: Any, start: Any) -> bool:
    """Whether ``modules`` names the modules ``start`` lays, in its order (a config dumped and
    read back: the list is laid again from ``start`` all the same)."""
    if not isinstance(modules, list) or not isinstance(start, dict):
        return False
    return [m.get("id") if isinstance(m, dict) else None for m in modules] == list(
        start.get("chain") or [])


def check_scenario(config: SwarmConfig) -> None:
    """ValueError ``scenario.J.KIND.FIELD: ...`` for a scenario that cannot run, as far as the
    config tells before the run: an unknown module, one listed twice, a split of a link that
    is not there, a disperse of a module that is docked at that point, a region too small for
    the modules at that separation. The links are followed phase by phase from the start; after
    an assemble phase of order auto they are not known (every module is in the chain)."""
    ids = config.module_ids
    links: set[tuple[str, str]] | None = set(config.start_links())
    """the links standing before the phase (None: every module linked, order unknown)"""
    assert config.scenario is not None
    for j, phase in enumerate(config.scenario):
        where = f"scenario.{j}.{phase.kind}"

        def known(mid: str, field: str, where: str = where) -> None:
            if mid not in ids:
                raise ValueError(f"{where}.{field}: unknown module {mid!r}")

        spec = phase.spec
        if isinstance(spec, AssemblePhase):
            check_order(where, spec.head, spec.order, ids)
            if spec.order != "auto":
                pairs = set(zip(spec.order[1:], spec.order, strict=False))
                for f, lead in sorted(links or ()):
                    if (f, lead) not in pairs:
                        raise ValueError(f"{where}.order: {f} is docked to {lead} at this point, "
                                         f"which the order does not keep (split it first)")
                links = pairs
            else:
                links = None
        elif isinstance(spec, SplitPhase):
            if spec.at != "all":
                for i, mid in enumerate(spec.at):
                    known(mid, f"at.{i}")
                    if mid in spec.at[:i]:
                        raise ValueError(f"{where}.at.{i}: {mid!r} listed twice")
                    if links is not None and mid not in {f for f, _ in links}:
                        raise ValueError(f"{where}.at.{i}: {mid!r} is not docked to anything at "
                                         f"this point")
            links = set() if spec.at == "all" or links is None else split_links(links, spec.at)
        elif isinstance(spec, DrivePhase):
            n_links = len(ids) - 1
            if links is not None and len(links) != n_links:
                raise ValueError(f"{where}: the chain must be assembled first ({len(links)} of "
                                 f"{n_links} links stand at this point)")
            robots = [config.robot_for(m) for m in ids]
            try:
                check_drive(spec.speed, spec.curvatures(), robots)
            except Infeasible as exc:
                raise ValueError(f"{where}: {exc}") from None
            if spec.path is not None and spec.turns() and any(r.coupling == "rigid"
                                                               for r in robots):
                raise ValueError(f"{where}.path: a chain of rigid docks cannot turn; give a "
                                 f"straight path or coupling: pin")
        elif isinstance(spec, DispersePhase):
            movers = list(spec.modules) if spec.modules != "all" else (
                [p.id for p in spec.poses] if spec.poses is not None else None)
            for i, mid in enumerate(movers or []):
                known(mid, f"modules.{i}" if spec.modules != "all" else f"poses.{i}.id")
                if spec.modules != "all" and mid in spec.modules[:i]:
                    raise ValueError(f"{where}.modules.{i}: {mid!r} listed twice")
                linked = {m for link in links for m in link} if links is not None else set(ids)
                if mid in linked:
                    raise ValueError(f"{where}: {mid} is in a chain at this point (split it "
                                     f"first)")
            if spec.region is not None:
                n = len(movers) if movers is not None else len(
                    [m for m in ids if links is not None
                     and m not in {x for link in links for x in link}])
                if n == 0:
                    raise ValueError(f"{where}: every module is in a chain at this point (split "
                                     f"first)")
                w, h = spec.region.area
                try:
                    check_scatter(n, w, h, spec.region.min_separation, config.robot)
                except ScatterError as exc:
                    field = "area" if exc.field == "n" else exc.field
                    raise ValueError(f"{where}.region.{field}: {exc.message}") from None


def check_order(where: str, head: str, order: list[str] | str, ids: list[str]) -> None:
    """ValueError ``WHERE.head|order.J: ...`` unless ``head`` (an id or auto) and ``order``
    (every id once, head first, or auto) name the modules ``ids``."""
    if head != "auto" and head not in ids:
        raise ValueError(f"{where}.head: unknown module {head!r}")
    if order == "auto":
        return
    for j, mid in enumerate(order):
        if mid not in ids:
            raise ValueError(f"{where}.order.{j}: unknown module {mid!r}")
        if mid in order[:j]:
            raise ValueError(f"{where}.order.{j}: {mid!r} listed twice")
    missing = [mid for mid in ids if mid not in order]
    if missing:
        raise ValueError(f"{where}.order: missing {', '.join(missing)}")
    if head != "auto" and order[0] != head:
        raise ValueError(f"{where}.order.0: {order[0]!r} is not the head {head!r}")


def split_links(links: set[tuple[str, str]], at: list[str]) -> set[tuple[str, str]]:
    """``links`` without those of the followers ``at`` and of every follower docked behind
    one of them."""
    leader = dict(links)
    behind = {f for f in leader if f in at}
    grown = True
    while grown:
        grown = False
        for f, lead in links:
            if lead in behind and f not in behind:
                behind.add(f)
                grown = True
    return {(f, lead) for f, lead in links if f not in behind}


PART_SIZE = 4
"""Followers per part of a parallel assembly with ``assembly.parts: auto``."""
PARTS_MAX = 8
"""The most parts a chain is built in (the last part's first waits this many part gaps back)."""


class AssemblySettings(_Strict):
    """The chain to build."""

    def parts_for(self, n: int) -> int:
        """How many parts a chain of ``n`` modules is built in (1 with ``sequential``)."""
        if self.strategy != "parallel":
            return 1
        if self.parts == "auto":
            return min(PARTS_MAX, max(1, -(-(n - 1) // PART_SIZE)))
        return self.parts

    @model_validator(mode="after")
    def _parts_parallel(self) -> AssemblySettings:
        if self.parts != "auto" and self.parts > 1 and self.strategy != "parallel":
            raise ValueError(f"parts {self.parts} needs strategy parallel (sequential docks "
                             f"one module at a time)")
        return self

    head: str = Field("auto", description="module id of the chain's head, or auto")
    order: list[str] | Literal["auto"] = Field(
        "auto", description="every module id once, head first, or auto (least total travel)"
    )
    strategy: Literal["parallel", "sequential"] = Field(
        "parallel", description="parallel: every follower assigned at once, staging until "
                                "its leader stands; sequential: the same plan, one follower at "
                                "a time (staging, then docking), the others idle"
    )
    staging: StagingSettings = Field(default_factory=StagingSettings,
                                     description="where a follower waits before it docks")
    parts: Annotated[int, Field(ge=1, le=PARTS_MAX)] | Literal["auto"] = Field(
        "auto", description="parallel: the chain is built in this many parts at once; the "
                            "first from the head, each other one behind its first module, "
                            "which waits on the chain's line (the n-th part n x part_gap behind "
                            "its slot), then docks towing it — to the part ahead of it as soon "
                            "as that one waits complete, or to the chain; auto: one part per "
                            f"{PART_SIZE} followers begun, at most {PARTS_MAX} (1: the chain "
                            "grows from the head alone)"
    )
    part_gap: float = Field(1.0, gt=0, le=5, description="how far behind its slot a part's "
                                                         "first module waits [m]")


class HeadPose(_Strict):
    """Where a starting chain's head stands: its P and heading (φ = 0)."""

    x: float = Field(0.0, ge=-WORLD_BOUND, le=WORLD_BOUND, description="x of the head's P [m]")
    y: float = Field(0.0, ge=-WORLD_BOUND, le=WORLD_BOUND, description="y of the head's P [m]")
    psi_deg: float = Field(0.0, ge=-360, le=360, description="the head's heading ψ [deg]")


class StartSettings(_Strict):
    """A run that starts assembled: the modules ``chain`` (head first) docked in that order,
    every joint straight and every pair of couplers meeting exactly, the head at
    ``head_pose`` — instead of a module list (``modules`` is then left out: the modules are
    the chain's, with the robot defaults)."""

    chain: list[str] = Field(min_length=1, max_length=MAX_MODULES,
                             description="module ids, head first, each once")
    head_pose: HeadPose = Field(default_factory=HeadPose, description="the head's pose")

    @field_validator("chain")
    @classmethod
    def _once(cls, chain: list[str]) -> list[str]:
        for j, mid in enumerate(chain):
            if not re.fullmatch(ID_PATTERN, mid):
                raise ParamError(str(j), f"{mid!r} is not a module id ({ID_PATTERN})")
            if mid in chain[:j]:
                raise ParamError(str(j), f"{mid!r} listed twice")
        return chain

    def module_specs(self, robot: RobotParams) -> list[dict[str, Any]]:
        """The modules as module-list entries, laid docked behind the head."""
        import numpy as np

        h = self.head_pose
        q = np.array([h.x, h.y, math.radians(h.psi_deg), 0.0])
        slots = slot_poses(q, len(self.chain) - 1, robot, robot)
        poses = [(h.x, h.y, math.radians(h.psi_deg)), *(tuple(p) for p in slots)]
        return [{"id": mid, "x": float(x), "y": float(y),
                 "psi_deg": math.degrees(math.remainder(float(psi), math.tau)), "phi_deg": 0.0}
                for mid, (x, y, psi) in zip(self.chain, poses, strict=True)]


PhaseKind = Literal["assemble", "split", "disperse", "hold", "reassemble", "drive"]
PHASE_KINDS: tuple[str, ...] = ("assemble", "split", "disperse", "hold", "reassemble", "drive")


class AssemblePhase(_Strict):
    """``assemble`` / ``reassemble``: build one chain of every module alive, as
    ``assembly`` says (strategy, staging); ``order`` and ``head`` as there (auto: least travel
    from where the modules stand now). Links that stand already must lie in the order."""

    head: str = Field("auto", description="module id of the chain's head, or auto")
    order: list[str] | Literal["auto"] = Field(
        "auto", description="every module id once, head first, or auto (least travel)")
    time_limit: float | None = Field(None, gt=0, le=MAX_WAIT * 100,
                                     description="sim seconds the phase may take (None: up to "
                                                 "sim.duration)")


class SplitPhase(_Strict):
    """``split``: undock at the given links (``at``: the followers whose link to their leader
    opens, or ``all``). Every module docked behind a split follower comes off too (a docked
    part of a chain does not drive as one). Each follower backs straight out along its
    leader's rear heading until ``clearance`` lies between it and the module ahead, all at
    once, the farthest at ``speed``."""

    at: list[str] | Literal["all"] = Field("all", description="followers to undock, or all")
    clearance: float = Field(0.3, gt=0, le=5, description="gap left between two modules [m]")
    speed: float = Field(0.15, gt=0, le=5, description="reverse speed of the farthest [m/s]")
    time_limit: float | None = Field(None, gt=0, le=MAX_WAIT * 100,
                                     description="sim seconds the phase may take")


class DisperseTarget(_Strict):
    """One module's goal in a ``disperse`` phase: its P and heading."""

    id: str = Field(pattern=ID_PATTERN, description="module id")
    x: float = Field(ge=-WORLD_BOUND, le=WORLD_BOUND, description="x of P [m]")
    y: float = Field(ge=-WORLD_BOUND, le=WORLD_BOUND, description="y of P [m]")
    psi_deg: float = Field(0.0, ge=-360, le=360, description="heading ψ [deg]")


class DisperseRegion(_Strict):
    """Goals drawn at random (as a scatter, :mod:`artpark_core.scatter`) in ``area`` centred at
    ``centre``, ``min_separation`` apart, from ``seed`` (None: from sim.seed and the phase's
    place); each module takes one by least total travel."""

    area: Area = Field(description="[width, height] [m]")
    centre: tuple[float, float] = Field((0.0, 0.0), description="[x, y] of its centre [m]")
    min_separation: float = Field(1.2, gt=0, le=100,
                                  description="least distance between two goals' P [m]")
    seed: int | None = Field(None, ge=0, description="seed of the draw")

    @field_validator("centre")
    @classmethod
    def _centre(cls, centre: tuple[float, float]) -> tuple[float, float]:
        if any(abs(c) > WORLD_BOUND for c in centre):
            raise ValueError(f"must lie within {WORLD_BOUND:g} m of the origin")
        return centre


class DispersePhase(_Strict):
    """``disperse``: ``modules`` (or every one standing free: in no link) drive to their
    goals — ``poses``, or drawn in ``region`` — with the docking controller aimed at each goal
    and the safety filter on, and stand there."""

    modules: list[str] | Literal["all"] = Field("all", description="who disperses")
    poses: list[DisperseTarget] | None = Field(None, description="each module's goal")
    region: DisperseRegion | None = Field(None, description="goals drawn in a region")
    time_limit: float | None = Field(None, gt=0, le=MAX_WAIT * 100,
                                     description="sim seconds the phase may take")

    @model_validator(mode="after")
    def _one_source(self) -> DispersePhase:
        if (self.poses is None) == (self.region is None):
            raise ValueError("give either poses or region")
        if self.poses is not None:
            ids = [p.id for p in self.poses]
            for j, mid in enumerate(ids):
                if mid in ids[:j]:
                    raise ParamError(f"poses.{j}.id", f"{mid!r} listed twice")
            if self.modules != "all" and sorted(self.modules) != sorted(ids):
                raise ParamError("poses", "must give a goal for each of modules, no more")
        return self


class DriveCircle(_Strict):
    """A circle for the head's P: its radius and which way it turns."""

    radius: float = Field(gt=0, le=WORLD_BOUND, description="radius [m]")
    turn: Literal["left", "right"] = Field("left", description="left or right")


class DrivePhase(_Strict):
    """``drive``: the assembled chain drives as one robot (``robot.coupling: pin``): the head's
    P follows a path — ``circle``, or a ``curvature`` profile [[s, κ], …] (κ [1/m] linear in
    the arc length s [m] between the points, constant beyond them; left positive) — at
    ``speed`` for ``length`` metres, every follower following its leader
    (:mod:`artpark_core.chain_model`). Ok when the head has driven it and the couplers stayed
    within ``max_gap`` of each other throughout."""

    speed: float = Field(0.1, gt=0, le=10, description="speed of the head's P [m/s]")
    length: float | None = Field(None, gt=0, le=WORLD_BOUND,
                                 description="path length to drive [m] (with path: to its end "
                                             "unless given)")
    circle: DriveCircle | None = Field(None, description="a circle")
    curvature: list[tuple[float, float]] | None = Field(
        None, min_length=1, max_length=10_000,
        description="[[s, kappa], ...]: the path's curvature [1/m] along its length s [m]")
    path: list[tuple[float, float]] | None = Field(
        None, min_length=2, max_length=10_000,
        description="[[x, y], ...]: waypoints [m] (world) the head's P pursues (pure pursuit "
                    "on its localisation, its curvature held within what the chain can "
                    "follow)")
    lookahead: float = Field(0.3, gt=0, le=100, description="pure pursuit's lookahead [m]")
    curvature_rate: float = Field(
        4.0, gt=0, le=1e4, description="pursuing a path: how fast the curvature may change "
                                       "along it [1/m per m] (a smooth path keeps the "
                                       "couplers together)")
    max_gap: float = Field(0.001, gt=0, le=1, description="couplers at most this far apart [m]")
    time_limit: float | None = Field(None, gt=0, le=MAX_WAIT * 100,
                                     description="sim seconds the phase may take")

    @model_validator(mode="after")
    def _one_path(self) -> DrivePhase:
        if sum(x is not None for x in (self.circle, self.curvature, self.path)) != 1:
            raise ValueError("give one of circle, curvature or path")
        if self.path is None and self.length is None:
            raise ParamError("length", "needed with circle or curvature")
        if self.path is not None:
            if any(not (abs(x) <= WORLD_BOUND and abs(y) <= WORLD_BOUND) for x, y in self.path):
                raise ParamError("path", f"waypoints beyond {WORLD_BOUND:g} m")
            if any(a == b for a, b in zip(self.path, self.path[1:], strict=False)):
                raise ParamError("path", "two waypoints in a row are the same")
        if self.curvature is not None:
            s = [p[0] for p in self.curvature]
            if any(b < a for a, b in zip(s, s[1:], strict=False)):
                raise ParamError("curvature", "the arc lengths s must not decrease")
            if any(abs(v) > 1e3 for p in self.curvature for v in p):
                raise ParamError("curvature", "values beyond 1000")
        return self

    def turns(self) -> bool:
        """Whether the path turns anywhere."""
        if self.path is not None:
            d = [(b[0] - a[0], b[1] - a[1]) for a, b in zip(self.path, self.path[1:],
                                                             strict=False)]
            return any(abs(u[0] * v[1] - u[1] * v[0]) > 1e-12 or u[0] * v[0] + u[1] * v[1] < 0
                       for u, v in zip(d, d[1:], strict=False))
        return any(k != 0 for k in self.curvatures())

    def curvature_at(self, s: float) -> float:
        """κ [1/m] of the path at arc length ``s`` [m] (circle or curvature profile)."""
        if self.circle is not None:
            return (1.0 if self.circle.turn == "left" else -1.0) / self.circle.radius
        assert self.curvature is not None
        pts = self.curvature
        if s <= pts[0][0]:
            return pts[0][1]
        for (s0, k0), (s1, k1) in zip(pts, pts[1:], strict=False):
            if s <= s1:
                return k0 if s1 == s0 else k0 + (k1 - k0) * (s - s0) / (s1 - s0)
        return pts[-1][1]

    def curvatures(self) -> list[float]:
        """Every curvature the path takes at its corners (its extremes lie among them); none
        known for waypoints (pursuit keeps the curvature within what the chain follows)."""
        if self.path is not None:
            return []
        return [self.curvature_at(0.0)] if self.circle is not None else [
            k for _, k in self.curvature or []]


class HoldPhase(_Strict):
    """``hold``: every module stands still for ``time``."""

    time: float = Field(gt=0, le=MAX_WAIT * 100, description="sim seconds to wait")


PHASE_MODELS: dict[str, type[BaseModel]] = {
    "assemble": AssemblePhase, "reassemble": AssemblePhase, "split": SplitPhase,
    "disperse": DispersePhase, "hold": HoldPhase, "drive": DrivePhase}


class PhaseSpec(_Strict):
    """One phase of a scenario: a mapping of one phase kind to its settings, e.g.
    ``{split: {at: all}}`` or ``{hold: {time: 2}}``."""

    kind: PhaseKind = Field(description="the phase (the mapping's one key)")
    spec: AssemblePhase | SplitPhase | DispersePhase | HoldPhase | DrivePhase = Field(
        description="its settings (the key's value)")

    @model_validator(mode="before")
    @classmethod
    def _one_kind(cls, data: Any) -> Any:
        if isinstance(data, dict) and set(data) == {"kind", "spec"}:
            data = {data["kind"]: data["spec"]}  # (a dumped config read back)
        if isinstance(data, str) and data in PHASE_KINDS:
            data = {data: {}}
        if not isinstance(data, dict) or len(data) != 1:
            raise ValueError(f"a phase is one of {', '.join(PHASE_KINDS)} with its settings, "
                             f"e.g. {{hold: {{time: 2}}}}")
        (kind, spec), = data.items()
        if kind not in PHASE_MODELS:
            raise ValueError(f"unknown phase {kind!r} (one of {', '.join(PHASE_KINDS)})")
        try:
            model = PHASE_MODELS[kind].model_validate({} if spec is None else spec)
        except ValidationError as exc:
            raise ValueError(f"{kind}.{first_error(exc)}") from None
        return {"kind": kind, "spec": model}

    def model_dump_phase(self) -> dict[str, Any]:
        return {self.kind: self.spec.model_dump(mode="json")}


class SupervisionSettings(_Strict):
    """What ``up`` does when one of its processes ends before the run is over."""

    restart: Literal["never", "on-failure"] = Field(
        "on-failure", description="on-failure: start a process again when it dies (killed, "
                                  "crashed, stalled); never: the run goes on without it")
    max_restarts: int = Field(3, ge=0, le=100,
                              description="restarts of one process at most, per run")
    backoff: float = Field(0.5, ge=0, le=60.0,
                           description="wall seconds before the first restart of a process; "
                                       "doubled for each further one")
    rejoin_timeout: float = Field(
        15.0, ge=0, le=MAX_WAIT,
        description="with restart on-failure: wall seconds the coordinator keeps a lost "
                    "module's place in the plan for its restart before planning around it")
    hub_timeout: float = Field(
        30.0, gt=0, le=MAX_WAIT,
        description="wall seconds the members wait for a lost coordinator to come back")
    recorder_lag: int = Field(
        20, ge=1, le=100_000,
        description="steps the recorder may fall behind the clock before the coordinator "
                    "holds the next Tick for it (for up to rejoin_timeout): a killed recorder "
                    "loses at most this many steps and what it took since its last flush")


class SwarmConfig(_Strict):
    """A swarm run."""

    swarm: str = Field(pattern=ID_PATTERN, description="swarm name: artpark/<swarm>/... keys")
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings,
                                 description="zenoh sessions: the hub's endpoints, modes")
    sim: SimSettings = Field(default_factory=SimSettings,
                             description="simulated time: steps, duration, seed, pacing")
    robot: RobotParams = Field(default_factory=RobotParams, description="robot defaults")
    controller: ControllerSettings = Field(default_factory=ControllerSettings,
                                           description="the parking controller of every module")
    perception: PerceptionSettings = Field(default_factory=PerceptionSettings,
                                           description="what a module senses of its target")
    modules: list[ModuleSpec] = Field(
        min_length=1, max_length=MAX_MODULES,
        description="the modules and their starts: a list, or {scatter: {n, area, "
                    "min_separation, seed}} expanded into m1..mN when the config loads",
        json_schema_extra=lambda schema: _scatter_schema(schema))
    assembly: AssemblySettings = Field(default_factory=AssemblySettings,
                                       description="the chain to build")
    avoidance: AvoidanceSettings = Field(default_factory=AvoidanceSettings,
                                         description="collision avoidance in every module")
    supervision: SupervisionSettings = Field(
        default_factory=SupervisionSettings,
        description="restarts of lost processes by 'up'")
    start: StartSettings | None = Field(
        None, description="start assembled: {chain: [ids, head first], head_pose: {x, y, "
                          "psi_deg}} instead of modules")
    scenario: list[PhaseSpec] | None = Field(
        None, min_length=1, max_length=1000,
        description="phases run in order, each a mapping of one kind (assemble, split, "
                    "disperse, hold, reassemble) to its settings; none: one assemble phase")

    _robots: dict[str, RobotParams] = PrivateAttr(default_factory=dict)

    @model_validator(mode="before")
    @classmethod
    def _expand_scatter(cls, data: Any) -> Any:
        """``modules: {scatter: ...}`` becomes the module list it stands for."""
        if isinstance(data, dict) and isinstance(data.get("modules"), dict):
            data = {**data, "modules": expand_scatter(data["modules"], data.get("robot"))}
        if isinstance(data, dict) and data.get("start") is not None:
            if "modules" in data and not _laid_by(data["modules"], data["start"]):
                raise ValueError("start: give the modules either as modules or as "
                                 "start.chain, not both")
            data = {**data, "modules": expand_start(data["start"], data.get("robot"))}
        return data

    @model_validator(mode="after")
    def _consistent(self) -> SwarmConfig:
        ids = [m.id for m in self.modules]
        for i, mid in enumerate(ids):
            if mid in ids[:i]:
                raise ValueError(f"modules.{i}.id: duplicate module id {mid!r}")
            if mid in RESERVED:
                raise ValueError(f"modules.{i}.id: {mid!r} is reserved")
        robots: dict[str, RobotParams] = {}
        base = asdict(self.robot)
        for i, m in enumerate(self.modules):
            try:
                robots[m.id] = ROBOT_ADAPTER.validate_python(_deep_merge(base, m.robot))
            except ValidationError as exc:
                raise ValueError(f"modules.{i}.robot.{first_error(exc)}") from None
            r = robots[m.id]
            phi_max = r.limits.phi_max_deg
            if phi_max is not None and abs(m.phi_deg) > phi_max:
                raise ValueError(f"modules.{i}.phi_deg: {m.phi_deg} is beyond the joint limit "
                                 f"{phi_max}")
            if r.l2 + r.l1 * math.cos(math.radians(m.phi_deg)) <= 0:
                raise ValueError(f"modules.{i}.phi_deg: {m.phi_deg} is at or beyond the "
                                 "singularity l2 + l1*cos(phi) = 0 of eq. 3")
        self._robots = robots
        a = self.assembly
        check_order("assembly", a.head, a.order, ids)
        self._check_registries()
        if self.scenario is not None:
            check_scenario(self)
        return self

    def phases(self) -> list[PhaseSpec]:
        """The scenario's phases (without ``scenario:``, one ``assemble`` phase as
        ``assembly`` says)."""
        if self.scenario is not None:
            return list(self.scenario)
        a = self.assembly
        return [PhaseSpec.model_validate({"assemble": {"head": a.head, "order": a.order}})]

    def start_links(self) -> list[tuple[str, str]]:
        """(follower, leader) of every link the run starts with (``start.chain``)."""
        chain = self.start.chain if self.start is not None else []
        return list(zip(chain[1:], chain, strict=False))

    def _check_registries(self) -> None:
        try:
            make_controller(self.controller.name, self.robot, self.controller.gains)
        except ValueError as exc:
            raise ValueError(f"controller: {exc}") from None
        if self.perception.feedback == "beacons":
            try:
                ESTIMATORS.lookup(self.perception.estimator_name())
            except ValueError as exc:
                raise ValueError(f"perception.estimator: {exc}") from None

    # -----------------------------------------------------------------------------------------

    @property
    def module_ids(self) -> list[str]:
        return [m.id for m in self.modules]

    def module(self, module_id: str) -> ModuleSpec:
        for m in self.modules:
            if m.id == module_id:
                return m
        raise KeyError(module_id)

    def index_of(self, module_id: str) -> int:
        return self.module_ids.index(module_id)

    def robot_for(self, module_id: str) -> RobotParams:
        """The robot of one module: the defaults with its overrides. (Read past pydantic's
        private-attribute lookup, ~2 µs a call: every module asks for its neighbours' robots
        every step.)"""
        return self.__pydantic_private__["_robots"][module_id]

    def with_overrides(self, *, seed: int | None = None, realtime: float | None = None
                       ) -> SwarmConfig:
        """A copy with command-line overrides applied (validated again)."""
        data = self.model_dump(mode="json")
        if seed is not None:
            data["sim"]["seed"] = seed
        if realtime is not None:
            data["sim"]["realtime"] = realtime
        try:
            return SwarmConfig.model_validate(data)
        except ValidationError as exc:
            raise UserError(f"command line: {first_error(exc)}") from None

    def summary_line(self) -> str:
        """One line: what this config runs."""
        p = self.perception
        fb = p.feedback if p.feedback == "truth" else (
            f"beacons/{p.estimator_name()} sigma={p.sigma_deg} deg")
        return (f"swarm {self.swarm}: {len(self.modules)} modules ({', '.join(self.module_ids)}), "
                f"controller {self.controller.name}, feedback {fb}, dt={self.sim.dt} s, "
                f"period={self.sim.control_period} s, duration<={self.sim.duration} s, "
                f"seed={self.sim.seed}, zenoh {','.join(self.zenoh.listen)}")


ROBOT_ADAPTER = TypeAdapter(RobotParams)
"""Validates a robot section (a mapping) into :class:`RobotParams`."""


def _scatter_schema(schema: dict[str, Any]) -> None:
    """The ``modules`` field's schema: the list, or a scatter (inlined: no definitions)."""
    listed = {k: schema.pop(k) for k in list(schema) if k not in ("description", "title")}
    scatter = ModulesScatter.model_json_schema(ref_template="#/$defs/{model}")
    defs = scatter.pop("$defs", {})
    scatter["properties"]["scatter"] = defs["ScatterSettings"]
    schema["anyOf"] = [listed, scatter]


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def first_error(exc: ValidationError) -> str:
    """``field.path: message`` of a validation error's first problem, on one line."""
    err = exc.errors()[0]
    path = [str(p) for p in err["loc"]]
    msg = str(err["msg"])
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix):]
    cause = (err.get("ctx") or {}).get("error")
    if isinstance(cause, ParamError):  # a robot dataclass names its own field
        path.append(cause.field)
        msg = cause.message
    msg = " ".join(msg.split())
    if err["type"] in ("extra_forbidden", "unexpected_keyword_argument"):
        msg = "unknown key"
    loc = ".".join(path)
    return f"{loc}: {msg}" if loc else msg


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader, but a mapping may not have the same key twice (YAML says keys are
    unique; PyYAML would keep the last one silently). Merge keys (``<<``) still override."""

    def construct_mapping(self, node: yaml.Node, deep: bool = False) -> dict[Any, Any]:
        if isinstance(node, yaml.MappingNode):
            first: dict[Any, yaml.Mark] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                mark = key_node.start_mark
                try:
                    before = first.get(key)
                except TypeError:
                    continue  # unhashable: SafeLoader reports it
                if before is not None:
                    raise DuplicateKeyError(key, before, mark)
                first[key] = mark
        return super().construct_mapping(node, deep=deep)  # type: ignore[arg-type]


class DuplicateKeyError(yaml.YAMLError):
    """A mapping key given twice, and where (the message has 1-based lines)."""

    def __init__(self, key: Any, first: yaml.Mark, again: yaml.Mark) -> None:
        where = (f"line {again.line + 1}" if again.line != first.line
                 else f"line {again.line + 1}, column {again.column + 1}")
        was = (f"line {first.line + 1}" if again.line != first.line
               else f"column {first.column + 1}")
        super().__init__(f"{where}: duplicate key {key!r} (first at {was})")
        self.key = key


def _file_kind(mode: int) -> str:
    for test, kind in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return "not a regular file"


def read_small_file(path: Path, limit: int = MAX_CONFIG_BYTES) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes; a one-line UserError naming
    ``path`` otherwise. Checked before reading: a FIFO, a device or a directory is refused, never
    opened for a blocking read (the check is made again on the opened file)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise UserError(f"{path}: not a regular file ({_file_kind(st.st_mode)})")
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise UserError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)  # the file we opened (it may have been replaced since the stat)
        if not stat.S_ISREG(st.st_mode):
            raise UserError(f"{path}: not a regular file ({_file_kind(st.st_mode)})")
        if st.st_size > limit:
            raise UserError(f"{path}: {st.st_size} bytes is too large for a config file "
                            f"(at most {limit})")
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, limit + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise UserError(f"{path}: cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if size > limit:
        raise UserError(f"{path}: too large for a config file (at most {limit} bytes)")
    return b"".join(chunks)


def load_config(path: str | Path) -> SwarmConfig:
    """Read and validate a swarm config; any problem is a one-line UserError naming the file."""
    p = Path(path)
    try:
        text = read_small_file(p).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(f"{p}: cannot read: {exc}") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader
    except DuplicateKeyError as exc:
        raise UserError(f"{p}: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise UserError(f"{p}: not YAML: {where}{problem}") from None
    except (ValueError, RecursionError) as exc:  # e.g. an integer of 5000 digits
        raise UserError(f"{p}: not YAML: {' '.join(str(exc).split()) or type(exc).__name__}"
                        ) from None
    if not isinstance(data, dict):
        raise UserError(f"{p}: not a YAML mapping of settings (got {type(data).__name__})")
    zen = data.get("zenoh")
    if isinstance(zen, dict):
        files = [("json5", zen)]
        if isinstance(zen.get("tls"), dict):
            files += [(f"tls.{k}", zen["tls"]) for k in ("root_ca_certificate",
                                                        "listen_certificate",
                                                        "listen_private_key")]
        for where, section in files:
            key = where.rpartition(".")[2]
            if not isinstance(section.get(key), str):
                continue
            f = Path(section[key])
            if not f.is_absolute():
                section[key] = str((p.parent / f).resolve())
            if not Path(section[key]).exists():
                raise UserError(f"{p}: zenoh.{where}: no such file {section[key]}")
            try:
                read_small_file(Path(section[key]))
            except UserError as exc:
                raise UserError(f"{p}: zenoh.{where}: {exc}") from None
    try:
        return SwarmConfig.model_validate(data)
    except ValidationError as exc:
        raise UserError(f"{p}: {first_error(exc)}") from None
    except RecursionError:
        raise UserError(f"{p}: nested too deeply") from None


def config_schema() -> dict[str, Any]:
    """The JSON Schema of swarm config files."""
    return SwarmConfig.model_json_schema()
