"""A module's robot side: what runs on the robot itself — estimator and controller.

It sees only its sensors (:class:`~modules.sensors.Readings`: joint encoder, beacon bearings or a
perfect pose sensor, the coupler latch) and its assignment, never the truth. Per step:

1. the coupler latched → phase ``docked``, the controller is dropped, v = ω = 0 from now on;
2. otherwise, while docking: the estimator (:mod:`artpark_core.estimation`) turns the bearings,
   φ and the last command into the state in the target frame; on that estimate alone
   :class:`artpark_core.arrival.Arrival` decides whether the module has arrived — then it
   stops (v = ω = 0) and asks to engage the latch (:attr:`RobotSide.engage`, which the world
   side sees with the command) — and otherwise the controller (:mod:`artpark_core.controllers`)
   turns the estimate into (v, ω); no usable estimate yet → stand still rather than guess.
   An engage that did not latch (the truth was out of tolerance) → drive on
   (:meth:`~artpark_core.arrival.Arrival.failed`).

3. while staging (parallel assembly): the controller drives to the staging pose, fed with
   its own localisation in the staging pose's frame — first to each of the assignment's
   via-points in turn, in its frame, passed once within :data:`VIA_REACHED` (whatever the
   heading; the next leg starts with a fresh plan); close enough
   (``assembly.staging.reached``) → phase ``waiting``, v = ω = 0, until the coordinator sends
   it to dock;
4. a moving module's command then passes the safety filter
   (:class:`artpark_core.avoidance.Avoider`) against the neighbours it senses — while docking
   from behind its leader, roughly aligned (:func:`coupling_ahead`), only its front body's
   coupling with the leader's rear body is exempt — with the priorities of the chain plan
   (lower slot first);
5. a detour: when the filter arms a back-off against a neighbour in the way that has stood
   still for a while (:class:`artpark_core.detour.Stillness`: a lost module's body, the head,
   a docked or waiting module) — not the leader it docks to — a docking or staging module,
   once the back-off is over, first drives to a via-point beside that body
   (:func:`artpark_core.detour.choose_via`) with a fresh controller of its kind aimed at a
   virtual target on the line through it (:func:`artpark_core.detour.virtual_target`), on its
   own localisation, as staging does; once past the body (:func:`artpark_core.detour.passed`)
   or after :data:`DETOUR_TIME`, it takes its task up again with a fresh plan (a new
   controller state and, docking, a new arrival check; the estimator kept tracking the
   leader's beacons throughout). The phase stays ``docking`` or ``staging``: the coordinator
   sees the same task.

6. undocking (a split): the latch opens and it backs straight out, on odometry, as far as
   the coordinator said, with the safety filter off (the way back is the chain's line);
7. driving (the assembled chain drives as one robot, task ``drive``): the head along the
   phase's path, each follower after its leader's rear axle as its leader's message of the same
   step and the pin's encoder tell (:meth:`RobotSide._drive`); the latches stay closed;
8. towed (assembly in parts, task ``follow``): a docked module rides behind its leader the same
   way while its part's first module docks (:meth:`RobotSide._follow`); a module that others
   are latched behind (:attr:`RobotSide.towing`) tells its rear axle's motion every step it
   docks, does not make way while it waits, and its filter leaves its own train out.

Idle, holding, waiting and docked modules command v = ω = 0 — but a waiting or idle module
that a module of higher priority presses against makes way (a back-off; a waiting one then
returns to its staging pose). A new ``dock`` task builds a fresh
controller and estimator for the new leader's beacons. An assignment the module cannot follow is
refused (:class:`~artpark_protocol.messages.Rejected`, nothing changes): a leader that is not a
module of the run or is the module itself, and any task once docked — the coupler is latched —
but ``undock`` from the leader it is docked to (the latch opens; the module backs out, or
stands, idle, free to take a new task: a split, or the coordinator splitting a chain whose
next slot a lost body blocks), ``drive`` after it and ``follow`` it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from artpark_core.arrival import Arrival
from artpark_core.avoidance import Avoider
from artpark_core.chain_model import (
    follower_motion,
    head_command,
    joint_rate_for,
    max_curvature,
    rear_motion,
)
from artpark_core.controllers import Controller, make_controller
from artpark_core.detour import Stillness, choose_via, detour_line, passed, virtual_target
from artpark_core.estimation import Estimator, make_estimator
from artpark_core.kinematics import (
    beacons_in_target,
    docking_target,
    heading_rate,
    rear_frame,
    state_in_frame,
)
from artpark_core.planning.pursuit import pursue
from artpark_core.robot import RobotParams
from artpark_protocol.checks import CONTRADICTORY, SELF_REFERENCE, UNKNOWN_ID
from artpark_protocol.config import DrivePhase, SwarmConfig
from artpark_protocol.messages import (
    MISADDRESSED,
    Assignment,
    Event,
    Phase,
    Rejected,
    RobotView,
    rides,
)
from modules.sensors import Readings

COUPLING_CONE = math.radians(30.0)
"""The leader's rear body is exempt from the safety filter only while the follower comes from
behind it heading within this of its rear heading — the way couplers meet; any other contact
with it (from the side, at a steep angle) is a collision like any other."""


def coupling_ahead(q: np.ndarray, leader_q: np.ndarray, leader: RobotParams) -> bool:
    """Whether a follower at q (4,) approaches the leader at ``leader_q`` (4,) the way couplers
    meet: its P behind the leader's rear axle R, its heading within :data:`COUPLING_CONE` of the
    leader's rear heading (both as sensed)."""
    rx, ry, psr = (float(c) for c in rear_frame(leader_q, leader))
    behind = (q[0] - rx) * math.cos(psr) + (q[1] - ry) * math.sin(psr) < 0
    return behind and abs(math.remainder(float(q[2]) - psr, math.tau)) <= COUPLING_CONE


VIA_REACHED = 0.25
"""[m] a via-point on the way to a staging pose is passed once P comes this close to it."""
DETOUR_TIME = 15.0
"""[s] a detour not past its blocker by then (driving, after the back-off) is given up: the
task resumes."""


DRIVE_END = 1e-3
"""[m] the head's drive is over with this little of its path left."""


def backout_steps(distance: float, speed: float, period: float) -> int:
    """Control periods of backing out ``distance`` [m] at no more than ``speed`` [m/s] (the
    speed is then lowered to cover it exactly)."""
    return max(1, math.ceil(distance / (speed * period) - 1e-9))


@dataclass
class Detour:
    """A drive to a via-point beside a standing blocker (module doc, step 5)."""

    via: np.ndarray
    """(3,) the via-point [x, y, heading] in the world"""
    target: np.ndarray
    """(3,) the virtual target the controller is aimed at (:func:`virtual_target`)"""
    line: np.ndarray
    """(2,) unit direction from the module's centre to the blocker's when the detour began"""
    blocker: str
    blocker_q: np.ndarray
    """(4,) the blocker's state as sensed when the detour began (it stands)"""
    blocker_params: RobotParams
    controller: Controller
    """a fresh controller of the module's kind, aimed at ``target``"""
    left: float = DETOUR_TIME
    """[s] of driving left before the detour is given up"""


class RobotSide:
    """The estimator and controller of module ``module_id`` of ``config``."""

    def __init__(self, config: SwarmConfig, module_id: str) -> None:
        self.config = config
        self.id = module_id
        self.params = config.robot_for(module_id)
        self.period = config.sim.control_period
        self.sigma = math.radians(config.perception.sigma_deg)
        self.beacon_feedback = config.perception.feedback == "beacons"
        self.assignment: Assignment | None = None
        self.phase: Phase = "idle"
        self.docked_to: str | None = None
        self.controller: Controller | None = None
        self.estimator: Estimator | None = None
        self.arrival: Arrival | None = None
        self.u = np.zeros(2)
        self.engage = False
        """this step's command asks the latch to close (the module has arrived, stopped)"""
        self.staging: np.ndarray | None = None
        """(3,) the staging pose [x, y, heading] (world) while staging or waiting"""
        self.route: list[np.ndarray] = []
        """via-points (3,) still to pass on the way to the staging pose (world)"""
        self.avoider = Avoider(self.params, self.period, config.avoidance)
        self.ranks: dict[str, int] = {}
        """each module's priority (its slot in the chain plan: lower goes first)"""
        self.stillness = Stillness(self.period)
        """how long each sensed neighbour has stood still"""
        self.detour: Detour | None = None
        """the detour under way (None: none)"""
        self.drive: DrivePhase | None = None
        """the drive under way (task ``drive``)"""
        self.driven = 0.0
        """[m] the head: how far it has driven on the drive's path"""
        self.kappa = 0.0
        """[1/m] the head: the curvature it steered last step"""
        self.drive_kmax = math.inf
        """[1/m] the sharpest curvature the chain can follow (pursuit holds within it)"""
        self.drive_steps = 0
        """steps driven since the drive task came (0: the first is next — the whole chain sets
        off in it, so a follower waits for its leader's motion then)"""
        self.rear: tuple[float, float] | None = None
        """driving, towed or towing: this step's motion of its rear axle (speed, rear heading
        rate), for its follower"""
        self.follow_steps = 0
        """steps towed since the follow task came (0: the first is next — its leader sets off
        in it)"""
        self.train: set[str] = set()
        """the modules latched behind it, all the way down (its filter leaves them out; the
        process sets it from the swarm's states each step)"""
        self.backout = 0
        """undocking: the steps of backing out left"""
        self.backout_speed = 0.0
        """[m/s] undocking: the speed it backs out at"""
        self.notes: list[str] = []
        """what the robot side decided that a log should tell (detours), taken by
        :meth:`take_notes`"""

    @property
    def towing(self) -> bool:
        """A module is latched behind it (:attr:`train`, which the process sets)."""
        return bool(self.train)

    @property
    def rides(self) -> bool:
        """It moves as a link of a chain: task ``drive`` (the head or a follower), or
        ``follow`` docked (towed)."""
        a = self.assignment
        return rides(a.task if a is not None else None, self.docked_to is not None)

    def set_order(self, order: list[str]) -> None:
        """The chain plan (head first), from the coordinator's chain message: the priorities
        (its own too, until an assignment brings one)."""
        self.ranks = {m: j for j, m in enumerate(order)}
        if self.assignment is None and self.id in self.ranks:
            self.avoider.rank = self.ranks[self.id]

    @property
    def leader(self) -> str | None:
        """The leader of the current ``dock`` or ``stage`` task (None for any other task)."""
        a = self.assignment
        return a.leader if a is not None and a.task in ("dock", "stage") else None

    @property
    def tracking(self) -> str | None:
        """Whose beacons the camera looks for: the leader, while docking to it."""
        return self.leader if self.phase == "docking" else None

    def refusal(self, a: Assignment) -> Rejected | None:
        """Why this module cannot follow ``a`` (None: it can)."""
        if a.to != self.id:
            return Rejected(MISADDRESSED, f"assignment to {a.to!r}, not {self.id!r}")
        if a.leader is not None and a.leader not in self.config.module_ids:
            return Rejected(UNKNOWN_ID, f"{a.task} {a.leader!r}: not a module of the run")
        if a.leader == self.id:
            return Rejected(SELF_REFERENCE, f"{a.task} {a.leader!r}: itself")
        if self.docked_to is not None and not (a.task in ("undock", "drive", "follow")
                                               and a.leader == self.docked_to):
            return Rejected(CONTRADICTORY, f"{a.task} {a.leader or ''}".strip()
                            + f" while docked to {self.docked_to}: ignored")
        return None

    def assign(self, a: Assignment) -> list[Event]:
        """Take a new assignment (the events to publish); a fresh controller and estimator for
        a new docking. :class:`Rejected` for one it cannot follow (:meth:`refusal`): nothing
        changes."""
        why = self.refusal(a)
        if why is not None:
            raise why
        old = self.assignment
        self.assignment = a
        self.avoider.rank = a.rank
        if old is not None and ((old.task, old.leader, old.pose, old.via)
                                == (a.task, a.leader, a.pose, a.via)):
            return []  # (the same task again: a pose sent anew is a new task)
        self.detour = None  # a new task: plans anew
        events = [Event(swarm=self.config.swarm, module=self.id, step=a.step,
                        sim_time=a.sim_time, kind="assigned",
                        text=f"{a.task} {a.leader or ''}".strip(),
                        data={"task": a.task, "leader": a.leader})]
        if a.task == "dock" and a.leader is not None:  # not docked: refusal() saw to that
            self.controller = make_controller(self.config.controller.name, self.params,
                                              self.config.controller.gains)
            self.controller.reset(None)
            self.controller.beyond_free = False  # the leader's body stands beyond the slot
            self.arrival = Arrival(self.params.tolerance, self.period)
            self.estimator = None
            if self.beacon_feedback:
                beacons = beacons_in_target(self.config.robot_for(a.leader), self.params)
                self.estimator = make_estimator(self.config.perception.estimator_name(),
                                                self.params, beacons, self.sigma)
                self.estimator.reset(None)
            self.phase = "docking"
            self.staging, self.route = None, []
        elif a.task == "stage" and a.pose is not None:
            self.controller = make_controller(self.config.controller.name, self.params,
                                              self.config.controller.gains)
            self.controller.reset(None)
            self.estimator = None
            self.staging = np.asarray(a.pose, dtype=float)
            self.route = [np.asarray(v, dtype=float) for v in a.via]
            self.phase = "staging"
        elif a.task == "undock":  # the latch opens: free, then it backs out (or stands)
            events = [Event(swarm=self.config.swarm, module=self.id, step=a.step,
                            sim_time=a.sim_time, kind="undocked", text=f"undocked from {a.leader}",
                            data={"task": a.task, "leader": a.leader})]
            self.controller = self.arrival = self.estimator = None
            self.docked_to, self.phase, self.staging = None, "idle", None
            if a.distance and a.speed:
                self.backout = backout_steps(a.distance, a.speed, self.period)
                self.backout_speed = a.distance / (self.backout * self.period)
                self.phase = "undocking"
        elif a.task == "drive" and a.drive is not None:
            self._begin_drive(a.drive)
            if a.leader is None:
                self.phase = "driving"
        elif a.task == "follow":
            self.follow_steps = 0  # (docked: refusal() saw to that; the phase stays)
        elif a.task == "hold":
            self.phase = "holding"
        elif a.task == "idle":
            self.phase = "idle"
        return events

    def resume(self, assignment: Assignment | None, docked_to: str | None,
               order: list[str], step: int | None = None) -> list[Event]:
        """A restarted process takes up where the lost one was: docked to ``docked_to`` (the
        latch held), else its last ``assignment`` again (a fresh controller and estimator);
        ``order`` the chain plan. The head of a drive takes up its path as far as the lost one
        had driven before ``step`` (its last state's step; :meth:`_drive_ahead`). The events to
        publish."""
        self.set_order(order)
        a = assignment
        if docked_to is not None:
            self.assignment = a
            self.phase, self.docked_to = "docked", docked_to
            if a is not None and a.task == "drive" and a.drive is not None:
                self._begin_drive(a.drive)  # (a follower: its leader's motion leads it)
            return []
        events = self.assign(a) if a is not None else []
        if a is not None and a.task == "drive" and a.drive is not None and step is not None:
            self._drive_ahead(step - a.step - 1)
        return events

    def _drive_ahead(self, steps: int) -> None:
        """The head of a drive, restarted: the path as far as ``steps`` steps of it took it
        (its first step is the one after the assignment's). Exact for a circle or curvature
        profile (on odometry alone); on waypoints only the length driven is (the curvature
        eased from zero again, pursuit on its localisation from where it stands)."""
        for _ in range(max(0, steps)):
            self.drive_steps += 1
            self._head_command(Readings(phi=0.0))

    def _begin_drive(self, phase: int) -> None:
        """Take up the run's drive phase ``phase`` (its spec; nothing driven yet)."""
        spec = self.config.phases()[phase].spec
        assert isinstance(spec, DrivePhase)  # (checks: a drive phase of the run)
        self.drive, self.driven, self.drive_steps, self.kappa = spec, 0.0, 0, 0.0
        robots = [self.config.robot_for(m) for m in self.config.module_ids]
        limits = [r.limits.phi_max for r in robots if r.limits.phi_max is not None]
        self.drive_kmax = max_curvature(min(limits), robots) if limits else math.inf

    def step(self, readings: Readings) -> tuple[np.ndarray, RobotView]:
        """The command (v, ω) for this step from its readings, and what the robot saw."""
        view = RobotView(controller=self.config.controller.name)
        u = np.zeros(2)
        engaged, self.engage = self.engage, False
        self.stillness.update(readings.neighbours)
        if self.phase == "undocking":
            return self._back_out(view)
        self.rear = None
        started = self.phase
        if self.assignment is not None and self.assignment.task == "drive":
            return self._drive(readings, view)
        if (self.assignment is not None and self.assignment.task == "follow"
                and self.docked_to is not None):
            return self._follow(readings, view)
        if self.phase == "docking" and readings.latched:
            self.phase = "docked"
            self.docked_to = self.leader
            self.controller = self.arrival = None
        elif self.phase == "docking" and (readings.pose is not None
                                          or readings.bearings is not None):
            if engaged:
                assert self.arrival is not None
                self.arrival.failed()  # asked to engage, the latch did not close: drive on
            u = self._control(readings, view)
        elif self.phase == "staging" and readings.position is not None:
            u = self._stage(readings, view)
        elif self.phase == "waiting" and not self.towing and self._crowded(readings):
            self.phase = "staging"  # make way, then return to the staging pose
        elif self.phase == "idle" and self._crowded(readings):
            pass  # make way (the back-off below), then stand where that left it
        moving = self.phase in ("docking", "staging") or (self.phase == "idle"
                                                          and self.avoider.backoff_left > 0)
        if moving and self.config.avoidance.enabled and not self.engage:
            u = self._avoid(u, readings, view)  # (arrived and stopped: nothing to filter)
        self.u = u
        if self.towing and "docking" in (started, self.phase):  # (and the step it latches)
            self.rear = self._rear_of(u, readings.phi)
        view.v, view.omega = float(u[0]), float(u[1])
        return u, view

    def _drive(self, readings: Readings, view: RobotView) -> tuple[np.ndarray, RobotView]:
        """The chain drives as one robot (:mod:`artpark_core.chain_model`). The head: its P
        along the phase's path (:meth:`_head_command`) until its end — then ``holding``. A
        follower: its P where its leader's rear
        axle carries the pin (:func:`~artpark_core.chain_model.follower_motion`, from the
        leader's message and the pin's encoder), its joint as its rear axle's no-slip demands;
        ``driving`` while its leader moves, ``docked`` once it stands. Either way its own rear
        axle's motion this step is :attr:`rear`, for its follower."""
        assert self.drive is not None
        self.drive_steps += 1
        if self.docked_to is None:  # the head
            u = self._head_command(readings)
        else:
            u = self._after_leader(readings)
            lead = readings.leader_rear
            moving = (lead is not None and readings.coupler_angle is not None
                      and (abs(lead[0]) > 0 or abs(lead[1]) > 0))
            self.phase = "driving" if moving else "docked"
        self.rear = self._rear_of(u, readings.phi)
        self.u = u
        view.v, view.omega = float(u[0]), float(u[1])
        return u, view

    def _follow(self, readings: Readings, view: RobotView) -> tuple[np.ndarray, RobotView]:
        """Towed (task ``follow``): behind its leader as a driving follower is
        (:meth:`_after_leader`), ``driving`` in every step its leader's motion came (its leader
        docks and says so every step, standing or not), ``docked`` once none comes."""
        self.follow_steps += 1
        u = self._after_leader(readings)
        self.phase = "driving" if readings.leader_rear is not None else "docked"
        self.rear = self._rear_of(u, readings.phi)
        self.u = u
        view.v, view.omega = float(u[0]), float(u[1])
        return u, view

    def _after_leader(self, readings: Readings) -> np.ndarray:
        """A docked follower's (v, ω): its P where its leader's rear axle carries the pin
        (:func:`~artpark_core.chain_model.follower_motion`, from the leader's message and the
        pin's encoder), its joint as its rear axle's no-slip demands; standing without them."""
        if readings.leader_rear is None or readings.coupler_angle is None:
            return np.zeros(2)
        assert self.docked_to is not None
        p = self.params
        v_r, pr = readings.leader_rear
        v, psidot = follower_motion(v_r, pr, readings.coupler_angle,
                                    self.config.robot_for(self.docked_to).rear_coupler,
                                    p.front_coupler)
        return np.array([v, joint_rate_for(psidot, v, readings.phi, p)])

    def _rear_of(self, u: np.ndarray, phi: float) -> tuple[float, float]:
        """Its rear axle's motion (speed, rear heading rate) under command ``u`` at body angle
        ``phi``."""
        p = self.params
        psidot = heading_rate(phi, float(u[0]), float(u[1]), p.l1, p.l2)
        return rear_motion(float(u[0]), psidot, float(u[1]), phi, p)

    def _head_command(self, readings: Readings) -> np.ndarray:
        """The head's (v, ω) on the drive's path: a circle or curvature profile on odometry, or
        waypoints by pure pursuit (:mod:`artpark_core.planning.pursuit`) on its localisation,
        the curvature held within what the chain can follow (:attr:`drive_kmax`); at the end
        (the length driven, or the path's last waypoint reached) it stops: ``holding``."""
        assert self.drive is not None
        spec, p, phi, dt = self.drive, self.params, readings.phi, self.period
        left = (spec.length - self.driven) if spec.length is not None else math.inf
        kappa = 0.0
        if spec.path is not None and readings.position is not None:
            aim = pursue(readings.position, np.asarray(spec.path, dtype=float), spec.lookahead)
            left = min(left, aim.left)
            step = spec.curvature_rate * spec.speed * dt  # a smooth path: κ eased
            kappa = max(self.kappa - step, min(self.kappa + step, aim.curvature))
            kappa = max(-self.drive_kmax, min(self.drive_kmax, kappa))
        elif spec.path is None:
            kappa = spec.curvature_at(self.driven)
        if left <= DRIVE_END:
            self.phase = "holding"
            return np.zeros(2)
        v = min(spec.speed, left / dt)
        self.driven += v * dt
        self.kappa = kappa
        return np.array(head_command(v, kappa, phi, p))

    def _back_out(self, view: RobotView) -> tuple[np.ndarray, RobotView]:
        """Undocking: straight back (ω = 0) at the back-out speed for the steps it takes, on
        odometry alone; then ``idle``, standing. The safety filter is off: the way back is the
        line the chain lay on, and the module behind backs out too, faster."""
        u = np.array([-self.backout_speed, 0.0])
        self.backout -= 1
        if self.backout <= 0:
            self.phase = "idle"
        self.u = u
        view.v, view.omega = float(u[0]), 0.0
        return u, view

    def _stage(self, readings: Readings, view: RobotView) -> np.ndarray:
        """Drive to the staging pose on localisation; there → ``waiting``."""
        assert self.controller is not None and self.staging is not None
        assert readings.position is not None
        q = np.array([*readings.position, readings.phi])
        if self.route and math.dist(q[:2], self.route[0][:2]) <= VIA_REACHED:
            self.route.pop(0)  # passed: on to the next, with a fresh plan
            self.controller.reset(None)
        local = state_in_frame(q, self.route[0] if self.route else self.staging)
        view.estimate = [float(x) for x in local]
        if self.detour is not None:
            u = self._drive_detour(readings, view)
            if u is not None:
                return u
        st = self.config.assembly.staging
        if (not self.route  # (a via-point is passed, not arrived at)
                and math.hypot(local[0], local[1]) <= st.reached
                and abs(local[2]) <= math.radians(st.reached_deg)  # (ψ' comes wrapped)
                and self.avoider.backoff_left <= 0):
            self.phase = "waiting"
            return np.zeros(2)
        v, omega = self.controller.command(local)
        view.progress = float(self.controller.progress(local))
        return np.array([float(v), float(omega)])

    def _neighbours(self, readings: Readings) -> tuple[list[str], np.ndarray, list, list[int]]:
        """The sensed neighbours: ids, states (K, 4), geometry, priority ranks."""
        ids = [m for m in readings.neighbours if m not in self.train]
        others = np.array([readings.neighbours[m] for m in ids]).reshape(-1, 4)
        robots = [self.config.robot_for(m) for m in ids]
        ranks = [self.ranks.get(m, len(self.ranks) + 1) for m in ids]
        return ids, others, robots, ranks

    def _crowded(self, readings: Readings) -> bool:
        """Waiting: whether a module of higher priority presses against it (make way)."""
        if not self.config.avoidance.enabled or readings.position is None:
            return False
        ids, others, robots, ranks = self._neighbours(readings)
        if not ids:
            return False
        return self.avoider.crowded(np.array([*readings.position, readings.phi]), others,
                                    robots, ranks)

    def _avoid(self, u: np.ndarray, readings: Readings, view: RobotView) -> np.ndarray:
        """The safety filter on ``u`` against the sensed neighbours (while docking, the coupling
        of its front with the leader's rear body exempt); without localisation, ``u``
        unchanged."""
        if readings.position is None:
            return u
        ids, others, robots, ranks = self._neighbours(readings)
        if not ids:
            return u
        partner = None
        if self.phase == "docking" and self.leader in ids:
            k = ids.index(self.leader)
            if coupling_ahead(np.array([*readings.position, readings.phi]), others[k],
                              robots[k]):
                partner = k
        q = np.array([*readings.position, readings.phi])
        out = self.avoider.command(q, u, others, robots, ranks, partner)
        if out.armed and out.blocker is not None and u[0] != 0:
            self._start_detour(q, ids, others, robots, out.blocker, reverse=bool(u[0] < 0))
        view.avoiding = out.active
        view.clearance = out.clearance if math.isfinite(out.clearance) else math.nan
        return out.u

    def _control(self, readings: Readings, view: RobotView) -> np.ndarray:
        """Estimate, then command."""
        assert self.controller is not None
        if self.estimator is None:
            assert readings.pose is not None
            estimate = readings.pose
        else:
            assert readings.bearings is not None
            view.bearings = [float(x) for x in readings.bearings]
            estimate = np.asarray(self.estimator.update(readings.bearings, readings.phi, self.u,
                                                        self.period), dtype=float)
            view.resection_quality = float(self.estimator.resection_quality)
            view.position_std = float(self.estimator.position_std)
        view.estimate = [float(x) for x in estimate]
        if not np.all(np.isfinite(estimate)):
            return np.zeros(2)  # nothing usable yet: stand still rather than guess
        if self.detour is not None:
            u = self._drive_detour(readings, view)  # the estimator above keeps up meanwhile
            if u is not None:
                return u
        assert self.arrival is not None
        if self.arrival.update(estimate):
            self.engage = True  # arrived: stop and engage
            view.progress = float(self.controller.progress(estimate))
            return np.zeros(2)
        v, omega = self.controller.command(estimate)
        view.progress = float(self.controller.progress(estimate))
        return np.array([float(v), float(omega)])

    # -- detours (module doc, step 5) ------------------------------------------------------

    def take_notes(self) -> list[str]:
        """The notes since the last call (for the process's log)."""
        notes, self.notes = self.notes, []
        return notes

    def _goal(self, ids: list[str], others: np.ndarray, robots: list[RobotParams]
              ) -> np.ndarray | None:
        """Where the task leads, in the world, as far as the readings tell: the staging pose,
        or the docking target behind the leader as sensed (None: the leader not in range)."""
        if self.phase == "staging" and self.staging is not None:
            return (self.route[0] if self.route else self.staging)[:2]
        if self.phase == "docking" and self.leader in ids:
            k = ids.index(self.leader)
            return docking_target(others[k], robots[k], self.params)[:2]
        return None

    def _start_detour(self, q: np.ndarray, ids: list[str], others: np.ndarray,
                      robots: list[RobotParams], k: int, reverse: bool) -> None:
        """The filter armed a back-off against neighbour ``k`` while the controller drove
        forward (or in ``reverse``): detour past it if it stands (not the leader being docked
        to, whose approach is the controller's own), is in the way and a side is free."""
        m = ids[k]
        if (self.phase not in ("docking", "staging")
                or (self.phase == "docking" and m == self.leader)
                or not self.stillness.standing(m)):
            return
        via = choose_via(q, self.params, k, others, robots, self._goal(ids, others, robots),
                         reverse)
        if via is None:
            return
        line, _ = detour_line(q, self.params, others[k], robots[k])
        self.avoider.retreat_straight()  # room to turn toward the via-point
        controller = make_controller(self.config.controller.name, self.params,
                                     self.config.controller.gains)
        controller.reset(None)
        self.detour = Detour(via=via, target=virtual_target(via, reverse), line=line, blocker=m,
                             blocker_q=others[k].copy(), blocker_params=robots[k],
                             controller=controller)
        self.notes.append(f"detour past {m} (standing {self.stillness.still_for(m):.1f} s) via "
                          f"({via[0]:.2f}, {via[1]:.2f})")

    def _drive_detour(self, readings: Readings, view: RobotView) -> np.ndarray | None:
        """The detour's command; None once it is over (the task's controller then starts
        afresh, and so does the arrival check). Nothing while the back-off drives (the filter
        replaces the command): the detour's controller plans from where the back-off ends."""
        d = self.detour
        assert d is not None
        if readings.position is None:
            self._end_detour("no localisation")
            return None
        if self.avoider.backoff_left > 0:
            return np.zeros(2)
        q = np.array([*readings.position, readings.phi])
        d.left -= self.period
        if passed(q, self.params, d.blocker_q, d.blocker_params, d.line):
            self._end_detour("past")
            return None
        if d.left <= 0:
            self._end_detour(f"given up after {DETOUR_TIME:g} s")
            return None
        local = state_in_frame(q, d.target)
        v, omega = d.controller.command(local)
        view.progress = float(d.controller.progress(local))
        return np.array([float(v), float(omega)])

    def _end_detour(self, why: str) -> None:
        """Back to the task, with a fresh plan."""
        assert self.detour is not None
        self.notes.append(f"detour past {self.detour.blocker} over: {why}")
        self.detour = None
        if self.controller is not None:
            self.controller.reset(None)
        if self.phase == "docking":
            self.arrival = Arrival(self.params.tolerance, self.period)
