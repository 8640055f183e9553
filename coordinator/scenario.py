"""A run's scenario: its phases (``scenario:`` in the config), run in order by the coordinator
(pure: no I/O).

:class:`Scenario` holds the run's :class:`~coordinator.chain.ChainBuilder` — the one account of
every module's truth, the links standing, the docks, faults and collisions — and once per step
answers, as it does, with the assignments and events to publish. Each phase ends when its
condition holds (ok) or, failing, at its own ``time_limit`` or when it cannot go on; a failed
phase ends the run. Without ``scenario:`` a run is one ``assemble`` phase.

- ``assemble`` / ``reassemble``: a new plan (:func:`plan_phase`: the given order, or least
  travel from where the modules stand, behind the chain standing if there is one) and a fresh
  builder that carries the old one's records on (:meth:`ChainBuilder.carry_on`); ok when every
  link of the plan is confirmed.
- ``split``: the followers to undock (:func:`split_plan`) open their latches and back straight
  out, all at once, each as far as the gaps ahead of it add up to; ok when every one of them
  stands free.
- ``disperse``: the modules standing free drive to their goals (``poses``, or drawn in
  ``region`` and taken by least travel: :func:`disperse_goals`) with the ``stage`` task; a goal
  whose body would overlap another's goal or a module that stays where it is fails the phase at
  once; ok when every one waits at its goal.
- ``hold``: ok after its time.
- ``drive``: the assembled chain drives as one robot (:mod:`artpark_core.chain_model`): every
  module is sent ``drive``; ok once the head has driven its path and every module stands again,
  with every pair of couplers within ``max_gap`` throughout (:class:`DriveWatch`, on the truth).

Every step, whatever the phase, the bodies are checked for contact
(:meth:`ChainBuilder.check_contacts`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from artpark_core.chain_model import Infeasible, check_drive
from artpark_core.contact import contacts
from artpark_core.kinematics import front_coupler, rear_coupler, rear_frame
from artpark_core.robot import RobotParams
from artpark_core.scatter import ScatterError, scatter_poses
from artpark_protocol.config import (
    AssemblePhase,
    DispersePhase,
    DrivePhase,
    HoldPhase,
    PhaseSpec,
    SplitPhase,
    SwarmConfig,
)
from artpark_protocol.messages import DriveRecord, ModuleState, PhaseRecord
from coordinator.assembly import least_travel, plan_chain, plan_rest
from coordinator.chain import Action, ChainBuilder

ASSEMBLY_KINDS = ("assemble", "reassemble")
DISPERSE_STREAM = 11
"""A disperse region without a seed draws from [sim.seed, this, the phase's index]."""


class PhaseFailed(Exception):
    """A phase that cannot go on; the message says why, in one line."""


def chains_of(links: Sequence[tuple[str, str]]) -> list[list[str]]:
    """The chains (head first) the (follower, leader) ``links`` make."""
    follower_of = {lead: f for f, lead in links}
    followers = set(follower_of.values())
    out = []
    for head in sorted({lead for _, lead in links} - followers):
        chain = [head]
        while chain[-1] in follower_of:
            chain.append(follower_of[chain[-1]])
        out.append(chain)
    return out


def plan_phase(spec: AssemblePhase, alive: Sequence[str], links: Sequence[tuple[str, str]],
               where: Mapping[str, np.ndarray], robots: Mapping[str, RobotParams],
               slot_robot: RobotParams, staging: tuple[float, float]) -> list[str]:
    """The chain an assembly phase builds, head first: ``spec.order`` as given, or least
    travel of the modules ``alive`` from ``where`` they stand — behind the chain standing
    (``links``) if there is one. PhaseFailed when the links standing do not fit the phase."""
    chains = chains_of(links)
    if len(chains) > 1:
        raise PhaseFailed(f"{len(chains)} chains stand ({'; '.join('-'.join(c) for c in chains)})"
                          f": one of them must split first")
    if spec.order != "auto":
        order = [m for m in spec.order if m in alive]
        pairs = set(zip(order[1:], order, strict=False))
        for f, lead in links:
            if (f, lead) not in pairs:
                raise PhaseFailed(f"{f} is docked to {lead}, which the order "
                                  f"{' <- '.join(order)} does not keep: split it first")
        return order
    if chains:
        keep = chains[0]
        if spec.head not in ("auto", keep[0]):
            raise PhaseFailed(f"the chain {'-'.join(keep)} stands; its head {keep[0]} cannot "
                              f"become a follower of {spec.head}: split it first")
        rest = [m for m in alive if m not in keep]
        return plan_rest(keep, rest, where, robots, slot_robot, staging, first_stands=True)[0]
    return plan_chain(list(alive), where, robots, slot_robot, spec.head, "auto", staging)


def split_plan(at: Sequence[str] | str, links: Sequence[tuple[str, str]], clearance: float
               ) -> dict[str, float]:
    """Which followers undock and how far each backs out [m]: those ``at`` (or every follower
    with ``all``) and every follower docked behind one of them — a docked part of a chain does
    not drive as one. Along a chain, the first to undock backs out ``clearance``, the next
    twice that, and so on: all at once, the gaps open together. PhaseFailed for one ``at`` that
    is docked to nothing."""
    leader_of = dict(links)
    if at != "all":
        for f in at:
            if f not in leader_of:
                raise PhaseFailed(f"{f} is docked to nothing")
    chosen = set(leader_of) if at == "all" else set(at)
    out: dict[str, float] = {}
    for chain in chains_of(links):
        depth = 0
        for f in chain[1:]:
            if f in chosen or depth:
                depth += 1
                out[f] = depth * clearance
    return out


def disperse_goals(spec: DispersePhase, movers: Sequence[str], where: Mapping[str, np.ndarray],
                   robot: RobotParams, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Each mover's goal [x, y, heading] (3,): as ``spec.poses`` give it, or drawn in
    ``spec.region`` (:func:`artpark_core.scatter.scatter_poses`, from ``rng``) and taken by
    least total travel from ``where`` they stand."""
    if spec.poses is not None:
        return {p.id: np.array([p.x, p.y, math.radians(p.psi_deg)]) for p in spec.poses
                if p.id in movers}
    region = spec.region
    assert region is not None
    w, h = region.area
    try:
        drawn = scatter_poses(len(movers), w, h, region.min_separation, rng, robot)
    except ScatterError as exc:
        raise PhaseFailed(f"region: {exc.message}") from None
    drawn[:, :2] += np.asarray(region.centre)
    order, _ = least_travel(list(movers), where, drawn)
    return {m: drawn[j] for j, m in enumerate(order)}


def overlapping_goal(goals: Mapping[str, np.ndarray], standing: Mapping[str, np.ndarray],
                     robots: Mapping[str, RobotParams]) -> str | None:
    """Why a goal cannot be reached, or None: a module's body at its goal (straight, φ = 0)
    overlapping another's goal or a module ``standing`` (its state) where it stays."""
    ids = [*goals, *standing]
    if len(ids) < 2:
        return None
    states = np.array([[*goals[m][:3], 0.0] for m in goals]
                      + [np.asarray(standing[m], dtype=float) for m in standing]).reshape(-1, 4)
    for c in contacts(states, [robots[m] for m in ids], []):
        a, b = ids[c.a], ids[c.b]
        if a in goals and b in goals:
            return f"{a}'s and {b}'s goals overlap"
        mover, other = (a, b) if a in goals else (b, a)
        g = goals[mover]
        return (f"{mover}'s goal ({g[0]:.2f}, {g[1]:.2f}) lies inside {other}, which stands "
                f"there")
    return None


def what(spec: DrivePhase) -> str:
    """What a drive drives, in words."""
    if spec.path is not None:
        return f"{len(spec.path)} waypoints" + (f" (at most {spec.length:g} m)"
                                                 if spec.length is not None else "")
    return f"{spec.length:g} m"


class DriveWatch:
    """A driving chain (``order``, head first) seen on the truth, step by step: the couplers'
    gaps, the axles' lateral velocities (from successive states, at the mean heading), the
    joints' margins, and the paths of the head's P and of the last rear axle."""

    def __init__(self, order: Sequence[str], robots: Sequence[RobotParams], period: float
                 ) -> None:
        self.order, self.robots, self.period = list(order), list(robots), period
        self.max_gap = 0.0
        self.start_gap = 0.0
        self.max_lateral = 0.0
        self.margin: float | None = None
        self.head_path: list[np.ndarray] = []
        self.tail_path: list[np.ndarray] = []
        self._prev: np.ndarray | None = None

    def update(self, last: Mapping[str, ModuleState]) -> None:
        q = np.array([last[m].q for m in self.order], dtype=float)
        gaps = [float(np.hypot(*(front_coupler(q[i], self.robots[i])
                                 - rear_coupler(q[i - 1], self.robots[i - 1]))))
                for i in range(1, len(q))]
        if self._prev is None:
            self.start_gap = max(gaps, default=0.0)
        self.max_gap = max([self.max_gap, *gaps])
        for r, qi in zip(self.robots, q, strict=True):
            if r.limits.phi_max is not None:
                m = math.degrees(r.limits.phi_max - abs(float(qi[3])))
                self.margin = m if self.margin is None else min(self.margin, m)
        if self._prev is not None:
            for r, a, b in zip(self.robots, self._prev, q, strict=True):
                for pa, pb in ((a[:3], b[:3]), (rear_frame(a, r), rear_frame(b, r))):
                    h = 0.5 * (pa[2] + pb[2])
                    d = (pb[:2] - pa[:2]) / self.period
                    self.max_lateral = max(self.max_lateral,
                                           abs(float(-math.sin(h) * d[0] + math.cos(h) * d[1])))
        if self._prev is None:  # the path behind the head: the chain's line as it set off
            for r, qi in zip(self.robots[::-1], q[::-1], strict=True):
                self.head_path += [rear_frame(qi, r)[:2].copy(), qi[:2].copy()]
        self._prev = q
        self.head_path.append(q[0, :2].copy())
        self.tail_path.append(rear_frame(q[-1], self.robots[-1])[:2].copy())

    def record(self) -> DriveRecord:
        """What the drive came to; the off-tracking: the last rear axle's largest distance
        from the polyline of the head's P (behind the head's start: the line the chain stood
        on)."""
        head = np.asarray(self.head_path)
        worst = 0.0
        if len(head) >= 2:
            a, ab = head[:-1], np.diff(head, axis=0)
            len2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
            for p in self.tail_path:
                s = np.clip(np.einsum("ij,ij->i", p - a, ab) / len2, 0.0, 1.0)
                d = np.hypot(*(a + s[:, None] * ab - p).T)
                worst = max(worst, float(d.min()))
        return DriveRecord(off_tracking=worst, max_gap=self.max_gap, start_gap=self.start_gap,
                           max_lateral_velocity=self.max_lateral, joint_margin_deg=self.margin)


class Scenario:
    """The phases of ``config`` over one run."""

    def __init__(self, config: SwarmConfig, *, builder: ChainBuilder | None = None,
                 ledger: Sequence[PhaseRecord] = ()) -> None:
        """``builder`` and ``ledger`` (the phases begun, from the chain message): a run taken
        over by a restarted coordinator — the phases over stay over, and the one under way,
        an assembly, goes on with ``builder``'s plan; any other begins anew."""
        self.config = config
        self.phases: list[PhaseSpec] = config.phases()
        self.index = 0
        """the phase under way (len(phases): all done)"""
        self.record: PhaseRecord | None = None
        """the phase under way, once begun"""
        self.failed: str | None = None
        """why the run's scenario failed (None: it did not)"""
        self.done_records: list[PhaseRecord] = []
        self.begun = -1
        """the step the phase under way began at: states of later steps answer its tasks"""
        self.splitting: dict[str, float] = {}
        """split: the followers still backing out, and how far each goes [m]"""
        self.goals: dict[str, np.ndarray] = {}
        """disperse: each mover's goal [x, y, heading]"""
        self.watch: DriveWatch | None = None
        """drive: what the truth says of it"""
        self.builder = self._first_builder() if builder is None else builder
        for rec in ledger:
            if rec.ok is None and rec.kind in ASSEMBLY_KINDS:
                self.record, self.index, self.begun = rec, rec.index, -1
                break
            if rec.ok is None:
                break
            self.done_records.append(rec)
            self.index = rec.index + 1

    def _first_builder(self) -> ChainBuilder:
        first = self.phases[0].spec
        links = self.config.start_links()
        if isinstance(first, AssemblePhase):
            order = self._plan(first, self.config.module_ids, links, None)
        else:
            order = self.config.start.chain if self.config.start else self.config.module_ids
        b = ChainBuilder(self.config, order)
        b.start_linked(links)
        if not isinstance(first, AssemblePhase):
            b.started = True  # no assembly under way: no head to hold
        return b

    def _plan(self, spec: AssemblePhase, alive: Sequence[str], links: Sequence[tuple[str, str]],
              b: ChainBuilder | None) -> list[str]:
        where = b.where() if b is not None else {
            m: np.asarray(self.config.module(m).q0()) for m in self.config.module_ids}
        st = self.config.assembly.staging
        robots = {m: self.config.robot_for(m) for m in self.config.module_ids}
        return plan_phase(spec, alive, links, where, robots, self.config.robot,
                          (st.back, st.side))

    # -------------------------------------------------------------------------------------

    @property
    def done(self) -> bool:
        """Every phase is over, or one failed."""
        return self.failed is not None or self.index >= len(self.phases)

    @property
    def ok(self) -> bool:
        return self.failed is None and self.index >= len(self.phases)

    @property
    def assembled(self) -> bool:
        """Every phase ok, and at the end every module alive in one chain."""
        return self.ok and self.builder.complete and not self.builder.broken

    @property
    def kind(self) -> str:
        """The phase under way (``done`` when over)."""
        return self.phases[self.index].kind if self.index < len(self.phases) else "done"

    def records(self) -> list[PhaseRecord]:
        """The phases begun so far (the one under way last, not over)."""
        return [*self.done_records, *([self.record] if self.record is not None else [])]

    def _answered(self, m: str, phase: str) -> bool:
        """Module ``m`` reported ``phase`` in a state made after the phase under way began."""
        s = self.builder.last.get(m)
        return s is not None and s.step > self.begun and s.phase == phase

    def _links(self) -> list[tuple[str, str]]:
        return [(f, d.leader) for f, d in self.builder.confirmed.items()]

    # -------------------------------------------------------------------------------------

    def step(self, k: int, t: float, states: dict[str, ModuleState]) -> list[Action]:
        """The states of step ``k`` → what to publish before Tick k + 1."""
        if self.done:
            return []
        b = self.builder
        actions: list[Action] = []
        if self.record is None:
            self.begun = k
            try:
                actions += self._begin(t)
            except PhaseFailed as exc:
                b.last.update(states)
                return actions + self._end(t, False, str(exc))
            b = self.builder
        phase = self.phases[self.index]
        spec = phase.spec
        if isinstance(spec, AssemblePhase):
            actions += b.step(k, t, states)
            if b.complete and not b.broken:
                return actions + self._end(t, True, f"{' <- '.join(b.order)} assembled")
            if b.broken:
                return actions + self._end(t, False, "no module of the plan is alive")
        else:
            b.last.update(states)
            actions += b.check_contacts(t)
            if isinstance(spec, SplitPhase):
                actions += self._split_step(t)
                if not self.splitting:
                    return actions + self._end(t, True, "every link split")
            elif isinstance(spec, DispersePhase):
                left = [m for m in self.goals if m not in b.lost
                        and not self._answered(m, "waiting")]
                if not left:
                    return actions + self._end(t, True, f"{len(self.goals)} modules at their "
                                                        f"goals")
            elif isinstance(spec, DrivePhase):
                assert self.watch is not None
                self.watch.update(b.last)
                head = b.order[0]
                if self._answered(head, "holding") and all(
                        self._answered(m, "docked") for m in b.order[1:]):
                    rec = self.watch.record()
                    assert self.record is not None
                    self.record.drive = rec
                    ok = rec.max_gap <= spec.max_gap
                    return actions + self._end(t, ok, (
                        f"drove {what(spec)}: couplers at most {rec.max_gap * 1000:.3f} mm "
                        f"apart ({rec.start_gap * 1000:.3f} mm as docked; limit "
                        f"{spec.max_gap * 1000:g}), last rear axle "
                        f"{rec.off_tracking * 1000:.1f} mm off the head's path"))
            elif isinstance(spec, HoldPhase):
                assert self.record is not None
                if t - self.record.start >= spec.time - 1e-9:
                    return actions + self._end(t, True, f"held {spec.time:g} s")
        limit = getattr(spec, "time_limit", None)
        assert self.record is not None
        if limit is not None and t - self.record.start >= limit - 1e-9:
            return actions + self._end(t, False, self._overdue(limit))
        return actions

    def _overdue(self, limit: float) -> str:
        spec, b = self.phases[self.index].spec, self.builder
        if isinstance(spec, AssemblePhase):
            return (f"{len(b.links)} of {len(b.order) - 1} links made within the time limit "
                    f"{limit:g} s")
        if isinstance(spec, SplitPhase):
            return f"{', '.join(self.splitting)} not out within the time limit {limit:g} s"
        if isinstance(spec, DispersePhase):
            left = [m for m in self.goals if not self._answered(m, "waiting")]
            return f"{', '.join(left)} not at their goals within the time limit {limit:g} s"
        return f"time limit {limit:g} s"

    def _begin(self, t: float) -> list[Action]:
        phase = self.phases[self.index]
        self.record = PhaseRecord(index=self.index, kind=phase.kind, start=t)
        b = self.builder
        alive = [m for m in self.config.module_ids if m not in b.lost]
        text = f"phase {self.index + 1}/{len(self.phases)}: {phase.kind}"
        actions = [Action("event", event="phase", text=f"{text} begins",
                          data=self.record.model_dump(mode="json"))]
        spec = phase.spec
        if isinstance(spec, AssemblePhase):
            if self.index > 0:
                order = self._plan(spec, alive, self._links(), b)
                nb = ChainBuilder(self.config, order)
                nb.carry_on(b, t)
                self.builder = nb
                actions.append(Action("event", event="replan",
                                      text=f"{phase.kind}: {' <- '.join(order)}",
                                      data={"cause": phase.kind, "module": order[0],
                                            "order": order, "moved": []}))
        elif isinstance(spec, SplitPhase):
            self.splitting = split_plan(spec.at, self._links(), spec.clearance)
            far = max(self.splitting.values(), default=0.0)
            v = min(spec.speed, b.config.robot.limits.v_max or spec.speed)
            for f, d in self.splitting.items():
                actions.append(Action("assign", module=f, task="undock",
                                      leader=b.confirmed[f].leader, rank=b.rank.get(f, 0),
                                      distance=d, speed=v * d / far))
            actions.append(Action("event", event="split",
                                  text=f"split: {', '.join(self.splitting) or 'nothing'} "
                                       f"undock and back out",
                                  data={"undock": dict(self.splitting)}))
        elif isinstance(spec, DrivePhase):
            if not b.complete or b.broken or b.lost:
                raise PhaseFailed(f"the chain is not assembled ({len(b.links)} of "
                                  f"{len(b.order) - 1} links)")
            robots = [self.config.robot_for(m) for m in b.order]
            try:
                check_drive(spec.speed, spec.curvatures(), robots)
            except Infeasible as exc:
                raise PhaseFailed(str(exc)) from None
            self.watch = DriveWatch(b.order, robots, self.config.sim.control_period)
            for m in b.order:
                lead = b.leader_of.get(m)
                actions.append(Action("assign", module=m, task="drive", leader=lead,
                                      rank=b.rank[m], drive=self.index))
            actions.append(Action("event", event="drive",
                                  text=f"{' <- '.join(b.order)} drives {what(spec)} at "
                                       f"{spec.speed:g} m/s",
                                  data={"order": b.order, "length": spec.length}))
        elif isinstance(spec, DispersePhase):
            linked = {m for link in self._links() for m in link}
            movers = ([m for m in spec.modules if m in alive] if spec.modules != "all" else
                      [p.id for p in spec.poses if p.id in alive] if spec.poses is not None
                      else [m for m in alive if m not in linked])
            for m in movers:
                if m in linked:
                    raise PhaseFailed(f"{m} is in a chain: split it first")
            where = b.where()
            seed = spec.region.seed if spec.region is not None else None
            rng = np.random.default_rng([self.config.sim.seed, DISPERSE_STREAM, self.index]
                                        if seed is None else seed)
            self.goals = disperse_goals(spec, movers, where, self.config.robot, rng)
            robots = {m: self.config.robot_for(m) for m in self.config.module_ids}
            standing = {m: where[m] for m in self.config.module_ids if m not in self.goals}
            why = overlapping_goal(self.goals, standing, robots)
            if why is not None:
                raise PhaseFailed(why)
            for j, m in enumerate(self.goals):
                pose = [float(c) for c in self.goals[m]]
                actions += [Action("assign", module=m, task="stage", pose=pose, rank=j + 1),
                            Action("event", event="assigned",
                                   text=f"{m} disperses to ({pose[0]:.2f}, {pose[1]:.2f})",
                                   data={"follower": m, "task": "stage", "pose": pose})]
        return actions

    def _split_step(self, t: float) -> list[Action]:
        """The followers backing out that now stand free leave their links."""
        b, out = self.builder, []
        for f in list(self.splitting):
            if f in b.lost or self._answered(f, "idle"):
                lead = b.confirmed[f].leader if f in b.confirmed else None
                del self.splitting[f]
                b.unlink(f)
                out.append(Action("event", event="undocked", text=f"{f} left {lead}",
                                  data={"follower": f, "leader": lead}))
        return out

    def _end(self, t: float, ok: bool, reason: str) -> list[Action]:
        rec = self.record
        assert rec is not None
        b = self.builder
        rec.end, rec.ok, rec.reason = t, ok, reason
        rec.docks = sum(rec.start <= d.sim_time <= t for d in b.dock_log)
        rec.collisions = sum(rec.start <= c.sim_time <= t for c in b.collisions)
        self.done_records.append(rec)
        self.record = None
        n = len(self.phases)
        text = (f"phase {self.index + 1}/{n}: {rec.kind} {'ok' if ok else 'FAILED'} after "
                f"{t - rec.start:.2f} s: {reason}")
        self.index += 1
        if not ok:
            self.failed = f"{rec.kind}: {reason}"
        self.goals, self.splitting = {}, {}
        return [Action("event", event="phase", text=text, data=rec.model_dump(mode="json"))]
