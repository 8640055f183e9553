"""The coordinator's bookkeeping for one assembly (pure: no I/O).

:class:`ChainBuilder` is fed the truth of every live module once per step and answers with
the assignments and events to publish. A follower is sent to dock only once its leader is
stationary (the head, or itself confirmed docked); a docking is confirmed when the follower
reports ``docked`` and the truth agrees: its P at the leader's docking target frame within the
follower's tolerance (position and heading, DESIGN §4). The chain is complete when every link
is confirmed. With ``assembly.strategy: parallel`` every follower is first sent to its staging
pose near its slot at once (:func:`coordinator.assembly.staging_poses`) — but the head's own
follower, whose leader stands from the start, docks at once if it starts behind its slot
(:meth:`ChainBuilder.behind_line`) — and sent to dock when its
leader stands and it waits at its staging pose (phase ``waiting``) or is already in the band
behind its slot heading along it (:meth:`ChainBuilder.behind_slot`): the approach then starts
behind the slot, clear of the others' corridors. A module that leaves, stalls or is
rejected is a fault; a fault on a module the chain still needs ends the assembly (it can no
longer complete).

Every step it also checks the bodies of all modules (their latest truth) for contact
(:mod:`artpark_core.contact`; the allowed pairs are the followers sent to dock, or docked, with
their leaders): each pair that touches now and did not at the previous step is a ``collision``
event and a :class:`~artpark_protocol.messages.CollisionRecord` of the result. A collision does
not end the run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from artpark_core.contact import contacts
from artpark_core.dock import check_dock
from artpark_core.kinematics import docking_target, front_coupler, rear_coupler
from artpark_protocol.config import SwarmConfig
from artpark_protocol.messages import (
    CollisionRecord,
    DockRecord,
    FaultRecord,
    FinalPose,
    ModuleResult,
    ModuleState,
    RunResult,
    Task,
)
from coordinator.assembly import slot_poses, staging_poses

RESTAGE_AFTER = 20.0
"""[s] of sim time without :data:`RESTAGE_PROGRESS` of headway after which a docking follower
is sent back to its staging pose."""
RESTAGE_PROGRESS = 0.05
"""[m] headway toward the docking target that counts as progress."""


@dataclass
class Action:
    """Something to publish: an assignment (``assign``) or a coordinator event (``event``)."""

    kind: str  # "assign" | "event"
    module: str | None = None
    task: Task | None = None
    leader: str | None = None
    pose: list[float] | None = None
    rank: int = 0
    event: str = ""
    text: str = ""
    data: dict[str, Any] = field(default_factory=dict)


class ChainBuilder:
    """Assembles ``order`` (head first) from the modules of ``config``."""

    def __init__(self, config: SwarmConfig, order: list[str]) -> None:
        self.config = config
        self.order = list(order)
        self.head = self.order[0]
        self.leader_of = {f: lead for lead, f in zip(self.order, self.order[1:], strict=False)}
        self.assigned: set[str] = set()
        self.confirmed: dict[str, DockRecord] = {}
        self.faults: list[FaultRecord] = []
        self.gone: set[str] = set()
        self.rejected: set[str] = set()
        self.started = False
        self.last: dict[str, ModuleState] = {}
        self.collisions: list[CollisionRecord] = []
        self.touching: set[tuple[str, str]] = set()
        """Module pairs (config order) in contact at the last step."""
        self._ids = list(config.module_ids)
        self._robots = [config.robot_for(m) for m in self._ids]
        self.rank = {m: j for j, m in enumerate(self.order)}
        """priority of each module when two block each other: its slot (the head first)"""
        self.parallel = config.assembly.strategy == "parallel"
        self.staged: set[str] = set()
        """followers sent to their staging pose (parallel assembly)"""
        self.slots: dict[str, list[float]] = {}
        """each follower's slot pose (its P when docked in the final chain, world)"""
        self.staging = self._staging_poses()
        self.restaged: set[str] = set()
        """followers sent back to their staging pose: they dock again only from there"""
        self.approach: dict[str, tuple[float, float]] = {}
        """docking followers: (least distance to the docking target so far [m], when [s])"""

    # -------------------------------------------------------------------------------------

    @property
    def complete(self) -> bool:
        return all(f in self.confirmed for f in self.leader_of)

    @property
    def broken(self) -> bool:
        """A module the chain still needs is gone: it can no longer complete."""
        return any(m in self.gone for m in self.order)

    @property
    def links(self) -> list[tuple[str, str]]:
        """Confirmed (follower, leader) links, in chain order."""
        return [(f, self.leader_of[f]) for f in self.order[1:] if f in self.confirmed]

    def assembled_chain(self) -> list[str]:
        """The chain as confirmed so far, head first (stops at the first unconfirmed link)."""
        chain = [self.head]
        for f in self.order[1:]:
            if f not in self.confirmed:
                break
            chain.append(f)
        return chain

    def stationary(self, module: str) -> bool:
        return module == self.head or module in self.confirmed

    def _watch_approach(self, f: str, lead: str, t: float) -> list[Action]:
        """A docking follower that has not come 5 cm closer to its target in
        :data:`RESTAGE_AFTER` s (stuck behind others, or on the wrong side of its leader) is
        sent back to its staging pose, to dock again from there."""
        s, ls = self.last.get(f), self.last.get(lead)
        if s is None or ls is None or f not in self.staging:
            return []
        target = docking_target(np.asarray(ls.q), self.config.robot_for(lead),
                                self.config.robot_for(f))
        d = math.hypot(s.q[0] - target[0], s.q[1] - target[1])
        best, since = self.approach.get(f, (math.inf, t))
        if d < best - RESTAGE_PROGRESS:
            self.approach[f] = (d, t)
            return []
        self.approach.setdefault(f, (best, since))
        if t - since < RESTAGE_AFTER:
            return []
        self.approach.pop(f)
        self.assigned.discard(f)
        self.staged.add(f)
        self.restaged.add(f)
        pose = self.staging[f]
        return [Action("assign", module=f, task="stage", leader=lead, pose=pose,
                       rank=self.rank[f]),
                Action("event", event="assigned",
                       text=f"{f} made no headway for {RESTAGE_AFTER:g} s: back to its staging "
                            f"pose ({pose[0]:.2f}, {pose[1]:.2f})",
                       data={"follower": f, "leader": lead, "task": "stage", "pose": pose})]

    def waiting(self, module: str) -> bool:
        """``module`` reported standing at its staging pose (its last state)."""
        s = self.last.get(module)
        return s is not None and s.phase == "waiting"

    def behind_line(self, module: str) -> bool:
        """``module`` stands behind its slot (anywhere across): a follower whose leader already
        stands may dock from there at once; one in front of its slot would have to drive round
        its leader, so it stages first."""
        s, slot = self.last.get(module), self.slots.get(module)
        if s is None or slot is None:
            return False
        along = math.cos(slot[2]) * (s.q[0] - slot[0]) + math.sin(slot[2]) * (s.q[1] - slot[1])
        return along <= -0.3

    def behind_slot(self, module: str) -> bool:
        """``module`` (staging) is already where its approach may start: in the band behind its
        slot that holds its staging pose, heading within 60° of the slot's heading."""
        s = self.last.get(module)
        slot = self.slots.get(module)
        if s is None or slot is None:
            return False
        st = self.config.assembly.staging
        c, si = math.cos(slot[2]), math.sin(slot[2])
        dx, dy = s.q[0] - slot[0], s.q[1] - slot[1]
        along, across = c * dx + si * dy, -si * dx + c * dy
        heading = math.remainder(s.q[2] - slot[2], math.tau)
        return (-(st.back + 0.3) <= along <= -0.3 and abs(across) <= st.side + 0.15
                and abs(heading) <= math.radians(60))

    def _staging_poses(self) -> dict[str, list[float]]:
        """Each follower's staging pose (world [x, y, heading]) near its slot in the final
        chain, which the head's start fixes (it stays put, each link adds a known offset)."""
        if len(self.order) < 2:
            return {}
        st = self.config.assembly.staging
        head = self.order[0]
        slots = slot_poses(np.asarray(self.config.module(head).q0()), len(self.order) - 1,
                           self.config.robot_for(head), self.config.robot)
        self.slots = {f: [float(c) for c in p] for f, p in zip(self.order[1:], slots, strict=True)}
        poses = staging_poses(slots, st.back, st.side)
        return {f: [float(c) for c in p] for f, p in zip(self.order[1:], poses, strict=True)}

    # -------------------------------------------------------------------------------------

    def fault(self, module: str, sim_time: float, kind: str, text: str) -> list[Action]:
        """Record a fault of ``module``: ``left`` (liveliness DELETE), ``stalled`` (no state
        within the step deadline) or ``rejected`` (claimed a docking the truth denies)."""
        self.faults.append(FaultRecord(module=module, sim_time=sim_time, kind=kind))
        actions = []
        if kind in ("left", "stalled"):
            self.gone.add(module)
        if kind == "rejected":
            self.rejected.add(module)
        if kind == "left":
            actions.append(Action("event", event="left", text=f"{module} left",
                                  data={"module": module}))
        actions.append(Action("event", event="fault", text=text,
                              data={"module": module, "kind": kind}))
        return actions

    def step(self, k: int, t: float, states: dict[str, ModuleState]) -> list[Action]:
        """The states of step ``k`` (every live module) → what to publish before Tick k + 1."""
        self.last.update(states)
        actions: list[Action] = []
        if not self.started:
            self.started = True
            actions.append(Action("assign", module=self.head, task="hold", rank=0))
            actions.append(Action("event", event="assigned", text=f"{self.head} heads the chain",
                                  data={"module": self.head, "task": "hold"}))
        for f, lead in self.leader_of.items():
            if (f in self.assigned and f not in self.confirmed and f not in self.rejected
                    and f in states):
                actions.extend(self._check_dock(f, lead, t, states))
                if f not in self.confirmed:
                    actions.extend(self._watch_approach(f, lead, t))
        for f in self.order[1:]:
            lead = self.leader_of[f]
            if f in self.assigned or f in self.gone or lead in self.gone:
                continue
            if self.parallel and f not in self.staged and not (self.stationary(lead)
                                                               and self.behind_line(f)):
                self.staged.add(f)
                pose = self.staging[f]
                actions.append(Action("assign", module=f, task="stage", leader=lead,
                                      pose=pose, rank=self.rank[f]))
                actions.append(Action("event", event="assigned",
                                      text=f"{f} stages at ({pose[0]:.2f}, {pose[1]:.2f}) "
                                           f"for {lead}",
                                      data={"follower": f, "leader": lead, "task": "stage",
                                            "pose": pose}))
            elif self.stationary(lead) and (f not in self.staged or self.waiting(f)
                                            or (f not in self.restaged
                                                and self.behind_slot(f))):
                self.assigned.add(f)
                self.restaged.discard(f)
                actions.append(Action("assign", module=f, task="dock", leader=lead,
                                      rank=self.rank[f]))
                actions.append(Action("event", event="assigned", text=f"{f} docks to {lead}",
                                      data={"follower": f, "leader": lead}))
        actions.extend(self._check_contacts(t))
        return actions

    def allowed_pairs(self) -> list[tuple[str, str]]:
        """(follower, leader) pairs whose coupling contact is exempt: every follower sent to
        dock (confirmed or still docking) with its leader."""
        return [(f, self.leader_of[f]) for f in self.order[1:] if f in self.assigned]

    def _check_contacts(self, t: float) -> list[Action]:
        ids = [m for m in self._ids if m in self.last]
        if len(ids) < 2:
            return []
        index = {m: i for i, m in enumerate(self._ids)}
        states = np.array([self.last[m].q for m in ids], dtype=float)
        robots = [self._robots[index[m]] for m in ids]
        local = {m: i for i, m in enumerate(ids)}
        allowed = [(local[f], local[lead]) for f, lead in self.allowed_pairs()
                   if f in local and lead in local]
        now: set[tuple[str, str]] = set()
        actions = []
        for c in contacts(states, robots, allowed):
            pair = (ids[c.a], ids[c.b])
            now.add(pair)
            if pair in self.touching:
                continue
            rec = CollisionRecord(a=pair[0], b=pair[1], sim_time=t, depth=c.depth,
                                  where=[c.where[0], c.where[1]])
            self.collisions.append(rec)
            actions.append(Action("event", event="collision",
                                  text=f"{pair[0]} hits {pair[1]}: {c.depth * 1000:.1f} mm deep "
                                       f"at ({c.where[0]:.3f}, {c.where[1]:.3f})",
                                  data=rec.model_dump(mode="json")))
        self.touching = now
        return actions

    def _check_dock(self, f: str, lead: str, t: float, states: dict[str, ModuleState]
                    ) -> list[Action]:
        s = states[f]
        if s.phase != "docked" or s.docked_to != lead:
            return []
        ls = states.get(lead) or self.last.get(lead)
        if ls is None:
            return []
        fp, lp = self.config.robot_for(f), self.config.robot_for(lead)
        check = check_dock(np.asarray(s.q), docking_target(np.asarray(ls.q), lp, fp),
                           fp.tolerance)
        pos, head = check.position_error, check.heading_error
        data = {"follower": f, "leader": lead, "position_error": pos,
                "heading_error_deg": math.degrees(head)}
        if check.docked:
            self.confirmed[f] = DockRecord(follower=f, leader=lead, sim_time=t,
                                           position_error=pos,
                                           heading_error_deg=math.degrees(head))
            return [Action("event", event="docked",
                           text=f"{f} docked to {lead}: {pos * 1000:.2f} mm, "
                                f"{math.degrees(head):.2f} deg", data=data)]
        return self.fault(f, t, "rejected", f"{f} claims docked to {lead} but is "
                          f"{pos * 1000:.1f} mm / {math.degrees(head):.2f} deg off")

    # -------------------------------------------------------------------------------------

    def result(self, steps: int, sim_time: float, reason: str, **extra: Any) -> RunResult:
        """The run's outcome as far as the coordinator knows it (the ``done`` event's data)."""
        modules: dict[str, ModuleResult] = {}
        for mid in self.config.module_ids:
            s = self.last.get(mid)
            q = np.asarray(s.q if s is not None else self.config.module(mid).q0(), dtype=float)
            p = self.config.robot_for(mid)
            dock = self.confirmed.get(mid)
            modules[mid] = ModuleResult(
                final=FinalPose(x=float(q[0]), y=float(q[1]), psi=float(q[2]), phi=float(q[3])),
                docked_to=dock.leader if dock else None,
                dock_time=dock.sim_time if dock else None,
                front_coupler=[float(c) for c in front_coupler(q, p)],
                rear_coupler=[float(c) for c in rear_coupler(q, p)],
            )
        return RunResult(
            assembled=self.complete and not self.broken,
            reason=reason,
            chain=self.assembled_chain(),
            order=self.order,
            steps=steps,
            sim_time=sim_time,
            modules=modules,
            docks=sorted(self.confirmed.values(), key=lambda d: d.sim_time),
            faults=list(self.faults),
            collisions=list(self.collisions),
            **extra,
        )
