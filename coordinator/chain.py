"""The coordinator's bookkeeping for one assembly (pure: no I/O).

:class:`ChainBuilder` is fed the truth of every live module once per step and answers with
the assignments and events to publish. A follower is sent to dock only once its leader is
stationary (the head, or itself confirmed docked); a docking is confirmed when the follower
reports ``docked`` and the truth agrees: its P at the leader's docking target frame within the
follower's tolerance (position and heading, DESIGN §4). The chain is complete when every link
is confirmed. With ``assembly.strategy: parallel`` every follower is first sent to its staging
pose near its slot at once (:func:`coordinator.assembly.staging_poses`) — but the head's own
follower, whose leader stands from the start, docks at once if it starts behind its slot,
not far off the chain's line (:meth:`ChainBuilder.behind_line`) — and sent to dock when its
leader stands and it waits at its staging pose (phase ``waiting``) or is already in the band
behind its slot heading along it (:meth:`ChainBuilder.behind_slot`): the approach then starts
behind the slot, clear of the others' corridors. ``sequential`` does the same one follower
at a time: a follower is sent off (to stage, or to dock from straight behind its slot,
:meth:`ChainBuilder.in_lane`) only once its leader stands, the others stay idle. A module
that leaves, stalls or is rejected is a fault.

In parts (parallel, ``assembly.parts``, :meth:`ChainBuilder.part_starts`): the followers are
cut into parts, the first the largest. The first part grows from the head as above. Every other
part's first module waits on the chain's line, n × ``assembly.part_gap`` behind its slot (for
the n-th part after the first); its part's other modules (its trailers) stage and dock behind it
as behind a chain's tail (:meth:`ChainBuilder._trailer_pose`), though it does not stand in the
chain yet. Once the module ahead of it stands — in the chain, or as the tail of the part ahead,
complete and waiting (:meth:`ChainBuilder.stands_parked`): one part_gap ahead either way — the
part's first docks, straight in along the line, towing every module docked behind it (task
``follow``); a train does not set off while another docks into it. So the parts join from the
back while the chain grows at the front. After :data:`PART_WAIT` a part's first goes with those
of its part that have docked, and the rest dock once it stands in the chain.

Losses (:meth:`ChainBuilder.lose`, when the coordinator gives a gone module up). Its body stays
where it last stood, an obstacle for the contact check as for the others' avoidance. A module
lost while docked — or the head, which never moves — stays in the chain as a passive link: its
latches hold, and its beacons (the rear LEDs) are taken to keep shining, so the chain still
grows behind it. A module lost before it docked is planned around: the modules ahead of it keep
their places, those behind it (and the one heading for it) are planned again, least travel
from where they are (:func:`coordinator.assembly.plan_rest`), and only those whose leader or
slot changed are assigned again. A lost module that comes back (:meth:`ChainBuilder.rejoin`)
takes its place again if it still has one, else joins the re-plan of every module not yet
docked. With parts being built, a module lost anywhere but in the chain splits the parts'
trains first (their docked followers undock, :meth:`ChainBuilder._split` with ``keep``), and
once they stand free the rest is planned again behind the chain. The chain is complete when
every link of the plan is confirmed: every module still alive is then in one chain.

Every step it also checks the bodies of all modules (their latest truth) for contact
(:mod:`artpark_core.contact`; the allowed pairs are the followers sent to dock, or docked, with
their leaders): each pair that touches now and did not at the previous step is a ``collision``
event and a :class:`~artpark_protocol.messages.CollisionRecord` of the result. A collision does
not end the run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from artpark_core.angles import wrap
from artpark_core.contact import contacts
from artpark_core.dock import check_dock
from artpark_core.kinematics import (
    docking_target,
    front_coupler,
    rear_coupler,
    relative,
    slot_poses,
)
from artpark_core.robot import RobotParams
from artpark_protocol.config import SwarmConfig
from artpark_protocol.messages import (
    CollisionRecord,
    DockRecord,
    FaultRecord,
    FinalPose,
    ModuleResult,
    ModuleState,
    ReplanRecord,
    ResumeRecord,
    RunResult,
    Task,
)
from coordinator.assembly import (
    blocked_slot,
    clear_staging,
    in_the_way,
    plan_rest,
    route_round,
    staging_poses,
)

RESTAGE_AFTER = 20.0
"""[s] of sim time without :data:`RESTAGE_PROGRESS` of headway after which a docking follower
is sent back to its staging pose."""
RESTAGE_PROGRESS = 0.05
"""[m] headway toward the docking target that counts as progress."""
PART_WAIT = 20.0
"""[s] of sim time a part's first module whose leader stands waits for the rest of its part to dock
behind it; then it docks towing those that have."""
STAGING_MOVED = 0.01
"""[m] a staging pose that moved farther than this in a new plan is sent again."""
AT_ONCE_ANGLE = math.radians(70.0)
"""[rad] the farthest off the chain's line, seen from its slot, that the head's follower may
start and still dock at once (:meth:`ChainBuilder.behind_line`). Measured on the bench's
16-module scatters: from 59° (``configs/5mod.yaml``) and 66° it docks as fast as after
staging or faster; from 80° (3.3 m across, 0.6 m behind) it took 82 s against 45 s staged."""
RELEASE_GAP = 0.05
"""[m] a follower whose leader a re-plan changed may touch its old leader (it was coupling to
it) until their couplers are this far apart."""


@dataclass
class Action:
    """Something to publish: an assignment (``assign``) or a coordinator event (``event``)."""

    kind: str  # "assign" | "event"
    module: str | None = None
    task: Task | None = None
    leader: str | None = None
    pose: list[float] | None = None
    via: list[list[float]] = field(default_factory=list)
    rank: int = 0
    distance: float | None = None
    speed: float | None = None
    drive: int | None = None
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
        self.lost: set[str] = set()
        """modules given up (:meth:`lose`) and not back"""
        self.replans: list[ReplanRecord] = []
        self.resumes: list[ResumeRecord] = []
        self.released: set[tuple[str, str]] = set()
        """(follower, old leader) pairs a re-plan parted, exempt from contact until apart"""
        self.assigned: set[str] = set()
        self.confirmed: dict[str, DockRecord] = {}
        """the links standing: each follower's dock (a link the run started with: at 0 s,
        errors 0)"""
        self.dock_log: list[DockRecord] = []
        """every dock confirmed in the run, in time order (a link split later stays here)"""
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
        self.parts = config.assembly.parts_for(len(self.order))
        """parts built at once (:meth:`part_starts`); 1: the chain grows from the head alone"""
        self.staged: set[str] = set()
        """followers sent to their staging pose"""
        self.sent: dict[str, list[float]] = {}
        """the staging pose each follower was last sent to"""
        self.part_ready: dict[str, float] = {}
        """parts' first modules: since when [s] their leader stands, their part not complete"""
        self.slots: dict[str, list[float]] = {}
        """each follower's slot pose (its P when docked in the final chain, world)"""
        self.staging: dict[str, list[float]] = {}
        self.staging = self._staging_poses()
        self.restaged: set[str] = set()
        """followers sent back to their staging pose: they dock again only from there"""
        self.approach: dict[str, tuple[float, float]] = {}
        """docking followers: (least distance to the docking target so far [m], when [s])"""
        self.splitting: dict[str, str] = {}
        """docked followers sent to undock (→ their leaders), the chain to be planned anew once
        every one of them stands free (:meth:`_split`)"""
        self.split_keep: list[str] | None = None
        """the chain a split keeps (the rest planned again behind it); None: all planned anew"""

    # -------------------------------------------------------------------------------------

    @property
    def complete(self) -> bool:
        return all(f in self.confirmed for f in self.leader_of)

    @property
    def broken(self) -> bool:
        """No module of the plan is alive any more: nothing can complete."""
        return all(m in self.gone or m in self.lost for m in self.order)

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
        """``module`` stands: the head, or docked — with parts, docked all the way to the
        head (a part's trailers dock while its first module still waits)."""
        if self.parts < 2:
            return module == self.head or module in self.confirmed
        return module == self.head or module in self.assembled_chain()

    def stands_parked(self, module: str) -> bool:
        """``module`` stands as the tail of a waiting train: linked (confirmed all the way)
        behind a part's first module that waits at its pose, not sent to dock yet — a later
        part's first may dock to it there (the train does not set off while one docks into
        it, :meth:`_towed`)."""
        if self.parts < 2 or module in self.gone or module in self.lost:
            return False
        i = self.order.index(module)
        while i > 0 and self.order[i] in self.confirmed:
            i -= 1
        root = self.order[i]
        return (self.leads_part(root) and root not in self.assigned and root not in self.gone
                and self.waiting(root))

    def leads_part(self, module: str) -> bool:
        """``module`` is the first module of a part after the first (:meth:`part_starts`)."""
        return module in self.leader_of and self.order.index(module) in self.part_starts()

    def part_starts(self) -> list[int]:
        """Chain indices of the parts' first modules after the first part (which starts at the
        head's follower): :attr:`parts` parts of the followers, the first the largest."""
        n = len(self.order) - 1
        if self.parts < 2 or n < 2 * self.parts:
            return []
        size = -(-n // self.parts)
        return [1 + j * size for j in range(1, self.parts) if 1 + j * size < len(self.order)]

    def part_head(self, f: str) -> str | None:
        """The first module of follower ``f``'s part, while that one is not in the chain yet:
        ``f`` docks behind it where it waits, and rides behind it as it docks (None: ``f``
        leads its part, or is in the first part, which is built from the head)."""
        if f not in self.leader_of:
            return None
        i = self.order.index(f)
        starts = [j for j in self.part_starts() if j <= i]
        if not starts or starts[-1] == i:
            return None
        gh = self.order[starts[-1]]
        return None if self.stationary(gh) else gh

    def trailers(self, f: str) -> list[str]:
        """The modules of the part ``f`` leads (none if it leads none), in chain order."""
        if f not in self.leader_of:
            return []
        i = self.order.index(f)
        starts = self.part_starts()
        if i not in starts:
            return []
        end = next((j for j in starts if j > i), len(self.order))
        return [m for m in self.order[i + 1:end] if m not in self.gone and m not in self.lost]

    def _trailer_pose(self, f: str, gh: str) -> list[float]:
        """Where trailer ``f`` waits: its staging pose (back, side, toe, alternating) for the
        slot it takes behind its part's first module ``gh`` standing at the pose it was sent
        to."""
        st = self.config.assembly.staging
        n = self.order.index(f) - self.order.index(gh)
        q = np.array([*self.sent[gh], 0.0])
        slot = slot_poses(q, n, self.config.robot_for(gh), self.config.robot)[-1]
        pose = staging_poses(slot[None, :], st.back, st.side, toe=math.radians(st.toe_deg),
                             first=self.order.index(f) - 1)[0]
        return [float(c) for c in pose]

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

    def _off_slot(self, module: str) -> tuple[float, float, float] | None:
        """Where ``module`` stands seen from its slot: (along the slot's heading, across it,
        heading off the slot's, wrapped) [m, m, rad]; None without a state or a slot."""
        s, slot = self.last.get(module), self.slots.get(module)
        if s is None or slot is None:
            return None
        along, across, heading = relative(np.asarray(slot), np.asarray(s.q[:3])).tolist()
        return along, across, heading

    def behind_line(self, module: str) -> bool:
        """``module`` stands behind its slot, within :data:`AT_ONCE_ANGLE` of the chain's line: a
        follower whose leader already stands may dock from there at once. One in front of its
        slot would have to drive round its leader, and one far out to the side would come in
        alongside the chain; both stage first."""
        off = self._off_slot(module)
        if off is None:
            return False
        along, across, _ = off
        return along <= -0.3 and abs(across) <= -along * math.tan(AT_ONCE_ANGLE)

    def in_lane(self, module: str) -> bool:
        """``module`` stands behind its slot and no farther across than its staging pose's
        band: from there the docking controller comes straight in (a sequential follower
        farther out stages first — sent to dock from metres across, it would come alongside
        the chain and be held there)."""
        off = self._off_slot(module)
        if off is None:
            return False
        along, across, _ = off
        return along <= -0.3 and abs(across) <= self.config.assembly.staging.side + 0.15

    def behind_slot(self, module: str) -> bool:
        """``module`` (staging) is already where its approach may start: in the band behind its
        slot that holds its staging pose, heading within 60° of the slot's heading."""
        off = self._off_slot(module)
        if off is None:
            return False
        along, across, heading = off
        st = self.config.assembly.staging
        return (-(st.back + 0.3) <= along <= -0.3 and abs(across) <= st.side + 0.15
                and abs(heading) <= math.radians(60))

    # -------------------------------------------------------------------------------------
    # losses and returns

    def _set_order(self, order: list[str]) -> list[str]:
        """A new plan: leaders, ranks, slots and staging poses again; the followers whose
        leader or slot changed lose their assignment (the next :meth:`step` sends them a new
        one) — those returned."""
        old_leader, old_rank = dict(self.leader_of), dict(self.rank)
        self.order = list(order)
        self.head = self.order[0]
        self.leader_of = {f: lead for lead, f in zip(self.order, self.order[1:], strict=False)}
        self.rank = {m: j for j, m in enumerate(self.order)}
        old_staging, self.staging = self.staging, self._staging_poses()
        moved = []
        for f, lead in self.leader_of.items():
            if f in self.confirmed or ((old_leader.get(f), old_rank.get(f)) == (lead,
                                                                               self.rank[f])
                                       and not self._staging_moved(old_staging, f)):
                continue
            moved.append(f)
            if f in self.assigned and old_leader.get(f) is not None:
                self.released.add((f, old_leader[f]))
            for group in (self.assigned, self.staged, self.restaged):
                group.discard(f)
            self.approach.pop(f, None)
            self.sent.pop(f, None)
            self.part_ready.pop(f, None)
        return moved

    def _staging_moved(self, old: Mapping[str, Sequence[float]], f: str) -> bool:
        """Whether ``f``'s staging pose moved (out of a lost body's way) in a new plan while
        ``f`` is on its way to the old one."""
        if (f not in self.staged or f in self.assigned or f not in old or f not in self.staging
                or self.waiting(f)):
            return False
        return math.dist(old[f][:2], self.staging[f][:2]) > STAGING_MOVED

    def where(self) -> dict[str, np.ndarray]:
        """Every module's latest state q (4,) (its start before it sent one)."""
        return {m: np.asarray(self.last[m].q if m in self.last else self.config.module(m).q0(),
                              dtype=float) for m in self._ids}

    def _replan(self, keep: list[str], rest: list[str], t: float, cause: str, module: str
                ) -> list[Action]:
        """Plan ``rest`` behind ``keep`` again (least travel from where they are). When a lost
        body blocks one of the new slots and nothing is docked yet, the whole chain is planned
        anew over the modules alive — every one tried as the head — on slots clear of the
        lost; when something is docked already, the chain splits (:meth:`_split`) to be
        planned anew so; when no chain of them is clear, the event says the slot is blocked."""
        staging, robots, where, obstacles = self._plan_inputs()
        order, _ = plan_rest(keep, rest, where, robots, self.config.robot, staging,
                             first_stands=bool(keep) and self.stationary(keep[-1]))
        blocked = blocked_slot(order, len(keep), where, robots, self.config.robot, obstacles)
        note = ""
        if blocked is not None:
            alive = [m for m in [*keep, *rest] if m not in self.lost]
            anew = self._plan_anew(alive)
            if anew is not None and not self.confirmed:
                order, blocked = anew, None
                note = "; the old slots are blocked: planned anew"
            elif anew is not None and not any(f in self.lost or lead in self.lost
                                              for f, lead in self.links):
                return self._split(t, cause, module, order[blocked - 1])
        if blocked is not None:
            note = (f"; slot {blocked} (behind {order[blocked - 1]}) is blocked by a lost "
                    f"module")
        return self._adopt(order, t, cause, module, note)

    def _plan_inputs(self) -> tuple[tuple[float, float] | None, dict[str, RobotParams],
                                    dict[str, np.ndarray], list[str]]:
        """What a plan is made from: the staging offsets (back, side) (either strategy stages
        first), every module's geometry, where each stands (:meth:`_where`) and the lost
        bodies."""
        a = self.config.assembly
        staging = (a.staging.back, a.staging.side)
        robots = {m: self.config.robot_for(m) for m in self._ids}
        return staging, robots, self.where(), sorted(self.lost)

    def _plan_anew(self, alive: list[str]) -> list[str] | None:
        """The least-travel chain of the modules ``alive``, every one tried as the head (it
        stands), whose slots no lost body blocks; None when there is none."""
        staging, robots, where, obstacles = self._plan_inputs()
        best: tuple[float, list[str]] | None = None
        for h in alive:
            cand, cost = plan_rest([h], [m for m in alive if m != h], where, robots,
                                   self.config.robot, staging, first_stands=True)
            if blocked_slot(cand, 1, where, robots, self.config.robot, obstacles) is None \
                    and (best is None or cost < best[0] - 1e-12):
                best = (cost, cand)
        return None if best is None else best[1]

    def _split(self, t: float, cause: str, module: str, tail: str | None,
               keep: list[str] | None = None) -> list[Action]:
        """The slot behind the docked ``tail`` is blocked by a lost body, and a chain of the
        modules alive with clear slots exists: every docked follower is sent to undock (the
        latch opens, it stands free); once all stand free (:meth:`step`), the chain is planned
        anew over every module alive (:meth:`_plan_anew`). With ``keep`` (the chain, head
        first): only the links behind it are split — the trains of parts not in the chain yet,
        when one of theirs is lost — and the rest is planned again behind it."""
        self.split_keep = keep
        self.splitting = {f: lead for f, lead in self.links if keep is None or f not in keep}
        self.replans.append(ReplanRecord(sim_time=t, cause=cause, module=module,
                                         order=self.order))
        why = (f"the slot behind {tail} is blocked by a lost module; the chain splits"
               if keep is None else "the parts not in the chain yet split")
        actions = [Action("event", event="replan",
                          text=f"chain planned again ({cause} {module}): {why} "
                               f"({', '.join(self.splitting)} undock) to be planned anew",
                          data={"cause": cause, "module": module, "order": self.order,
                                "moved": [], "split": list(self.splitting)})]
        for f, lead in self.splitting.items():
            actions.append(Action("assign", module=f, task="undock", leader=lead,
                                  rank=self.rank[f]))
        return actions

    def _undocked(self, t: float, states: dict[str, ModuleState]) -> list[Action]:
        """Splitting: the followers that now stand free leave the chain (their couplers may
        touch their old leaders' until apart); when the last has, the chain is planned anew."""
        for f, lead in list(self.splitting.items()):
            s = states.get(f)
            if f in self.lost or (s is not None and s.docked_to is None
                                  and s.phase != "docked"):
                del self.splitting[f]
                self.confirmed.pop(f, None)
                self.released.add((f, lead))
                for group in (self.assigned, self.staged, self.restaged):
                    group.discard(f)
        if self.splitting:
            return []
        alive = [m for m in self._ids if m not in self.lost]
        keep, self.split_keep = self.split_keep, None
        if keep is not None:
            return self._replan(keep, [m for m in self.order if m not in keep and m in alive],
                                t, "split", self.head)
        order = self._plan_anew(alive)
        if order is None:  # the world changed meanwhile: grow behind the old head again
            return self._replan([self.head], [m for m in alive if m != self.head], t, "split",
                                self.head)
        return self._adopt(order, t, "split", self.head, "; planned anew after the split")

    def _adopt(self, order: list[str], t: float, cause: str, module: str, note: str
               ) -> list[Action]:
        """Take ``order`` as the plan: the replan record and event, and a hold task for a new
        head."""
        old_head = self.head
        moved = self._set_order(order)
        self.replans.append(ReplanRecord(sim_time=t, cause=cause, module=module, order=order))
        actions = [Action("event", event="replan",
                          text=f"chain planned again ({cause} {module}): {' <- '.join(order)}"
                               + (f"; new tasks for {', '.join(moved)}" if moved else "") + note,
                          data={"cause": cause, "module": module, "order": order,
                                "moved": moved})]
        if self.head != old_head:
            actions += [Action("assign", module=self.head, task="hold", rank=0),
                        Action("event", event="assigned", text=f"{self.head} heads the chain",
                               data={"module": self.head, "task": "hold"})]
        return actions

    def lose(self, module: str, t: float, cause: str) -> list[Action]:
        """Give ``module`` up (gone and not back in time): plan around it (module docstring)."""
        self.gone.add(module)
        self.lost.add(module)
        chain = self.assembled_chain()
        if module in self.order and module not in chain and any(
                f not in chain for f, _ in self.links):
            # trains off the chain (parts being built) cannot be planned around module by
            # module, nor towed with a lost one in them
            return self._split(t, cause, module, None, keep=chain)
        if module not in self.order or module == self.head or module in self.confirmed:
            return [Action("event", event="replan",
                           text=f"{module} lost ({cause}); it stays in the chain as a passive "
                                f"link", data={"cause": cause, "module": module,
                                               "order": self.order, "moved": []})]
        i = self.order.index(module)
        rest = list(self.order[i + 1:])
        return self._replan(self.order[:i], rest, t, cause, module)

    def rejoin(self, module: str, t: float) -> list[Action]:
        """``module`` is back (a restarted process): its old place if it still has one, else a
        re-plan of every module not yet docked, itself among them."""
        self.gone.discard(module)
        self.rejected.discard(module)
        back = [Action("event", event="rejoined", text=f"{module} is back",
                       data={"module": module})]
        if module not in self.lost:
            return back
        self.lost.discard(module)
        if module in self.order:
            return back
        keep = self.assembled_chain()
        rest = [m for m in self.order if m not in keep] + [module]
        return back + self._replan(keep, rest, t, "rejoined", module)

    def _staging_poses(self) -> dict[str, list[float]]:
        """Each follower's staging pose (world [x, y, heading]) near its slot in the final
        chain, and its slot (:attr:`slots`). The slots are laid behind the chain assembled so
        far — the head alone at first, which stays put, each link adding a known offset — from
        where its tail truly stands: a dock within tolerance leaves the tail's body angle up to
        a few degrees, so slots predicted from the head alone drift centimetres off the chain
        a few links down. The assembled followers keep theirs."""
        if len(self.order) < 2:
            return {}
        st = self.config.assembly.staging
        chain = self.assembled_chain()
        tail, rest = chain[-1], self.order[len(chain):]
        _, robots, where, lost = self._plan_inputs()
        slots = slot_poses(where[tail], len(rest), robots[tail], self.config.robot)
        self.slots = {f: p for f, p in self.slots.items() if f in chain}
        self.slots.update({f: [float(c) for c in p] for f, p in zip(rest, slots, strict=True)})
        poses = clear_staging(slots, st.back, st.side, where, robots, self.config.robot, lost,
                              toe=math.radians(st.toe_deg), first=len(chain) - 1)
        kept = {f: p for f, p in self.staging.items() if f in chain}
        if self.parts > 1:  # a part's first waits on the line; a trailer's pose is its head's
            poses = np.array(poses, dtype=float)
            at = {f: k for k, f in enumerate(rest)}
            for n, j in enumerate(self.part_starts(), 1):  # each part behind the one before
                f = self.order[j]
                if f in at:
                    poses[at[f]] = staging_poses(slots[at[f]][None, :],
                                                 n * self.config.assembly.part_gap, 0.0)[0]
            kept |= {f: self.sent[f] for f in rest if f in self.sent and f in self.staged
                     and self.part_head(f) is not None}
        return {f: [float(c) for c in p] for f, p in zip(rest, poses, strict=True)} | kept

    def carry_on(self, old: ChainBuilder, t: float) -> None:
        """A new phase's plan takes over the run from ``old``: what is known of every module,
        the records, the losses, and the links standing that this plan keeps (the new head
        is told to hold at the next :meth:`step`)."""
        self.last, self.dock_log = old.last, old.dock_log
        self.faults, self.collisions = old.faults, old.collisions
        self.replans, self.resumes = old.replans, old.resumes
        self.lost, self.gone, self.rejected = old.lost, old.gone, old.rejected
        self.touching, self.released = old.touching, set(old.released)
        for f, d in old.confirmed.items():
            if self.leader_of.get(f) == d.leader:
                self.confirmed[f] = d
                self.assigned.add(f)
        self.lay_out()

    def start_linked(self, links: Sequence[tuple[str, str]]) -> None:
        """The run starts with these (follower, leader) links made (``start.chain``)."""
        for f, lead in links:
            self.confirmed[f] = DockRecord(follower=f, leader=lead, sim_time=0.0,
                                           position_error=0.0, heading_error_deg=0.0)
            self.assigned.add(f)
        self.lay_out()

    def unlink(self, f: str) -> None:
        """The link of follower ``f`` is open: it stands free (it may touch its old leader's
        coupler until they are apart)."""
        d = self.confirmed.pop(f, None)
        if d is not None:
            self.released.add((f, d.leader))
        for group in (self.assigned, self.staged, self.restaged):
            group.discard(f)

    def lay_out(self) -> None:
        """The slots and staging poses laid behind the chain as it stands: at each new link,
        when a new phase's plan takes over, and for a coordinator that takes a run over (once
        it has filled :attr:`last` and :attr:`confirmed`)."""
        self.staging = self._staging_poses()

    # -------------------------------------------------------------------------------------

    def fault(self, module: str, sim_time: float, kind: str, text: str) -> list[Action]:
        """Record a fault of ``module``: ``left`` (liveliness DELETE), ``stalled`` (no state
        within the step deadline) or ``rejected`` (claimed a docking the truth denies)."""
        self.faults.append(FaultRecord(module=module, sim_time=sim_time, kind=kind))
        actions = []
        if kind in ("left", "stalled") and module in self._ids:
            self.gone.add(module)  # the caller decides when to give it up (lose)
        if kind == "rejected":
            self.rejected.add(module)
        if kind == "left":
            actions.append(Action("event", event="left", text=f"{module} left",
                                  data={"module": module}))
        actions.append(Action("event", event="fault", text=text,
                              data={"module": module, "kind": kind}))
        return actions

    def latest(self, k: int) -> list[ModuleState]:
        """The latest counted state before step ``k`` of every module (a lost one's last), in
        the config's order: what Tick ``k`` carries."""
        return [s for m in self._ids if (s := self.last.get(m)) is not None and s.step < k]

    def step(self, k: int, t: float, states: dict[str, ModuleState]) -> list[Action]:
        """The states of step ``k`` (every live module) → what to publish before Tick k + 1."""
        self.last.update(states)
        actions: list[Action] = []
        if not self.started:
            self.started = True
            actions.append(Action("assign", module=self.head, task="hold", rank=0))
            actions.append(Action("event", event="assigned", text=f"{self.head} heads the chain",
                                  data={"module": self.head, "task": "hold"}))
        if self.splitting:
            actions.extend(self._undocked(t, states))
            if self.splitting:
                actions.extend(self.check_contacts(t))
                return actions
        for f, lead in self.leader_of.items():
            if (f in self.assigned and f not in self.confirmed and f not in self.rejected
                    and f in states and f not in self.gone):
                actions.extend(self._check_dock(f, lead, t, states))
                if f not in self.confirmed:
                    actions.extend(self._watch_approach(f, lead, t))
                elif f in self.assembled_chain():
                    # a link was made: the slots behind it from where the new tail truly
                    # stands. A follower on its way keeps the pose it was sent to: sent anew to
                    # one a few centimetres off, it turns about on its way in (16 modules, the
                    # bench's scatter 2 of seed 7: 127.95 s with, 89.50 s without), and from
                    # the old one it still comes in inside the docking controller's cone.
                    self.lay_out()
        for f in self.order[1:]:
            lead = self.leader_of[f]
            if f in self.assigned or f in self.gone:
                continue  # (a gone leader that stands — docked, or the head — is docked to)
            gh = self.part_head(f)
            if gh is not None:
                actions.extend(self._trailer_step(f, lead, gh))
                continue
            train = self.trailers(f)
            ready = self.parallel or self.stationary(lead)  # sequential: one at a time
            at_once = (self.behind_line(f) and not train) if self.parallel else self.in_lane(f)
            if ready and f not in self.staged and not (self.stationary(lead) and at_once):
                actions.extend(self._stage(f, lead, f"{f} stages"))
                if not self.parallel:
                    actions.extend(self._make_way(f))
            elif (self.stationary(lead) or (self.leads_part(f) and self.stands_parked(lead))) and (
                    f not in self.staged or self.waiting(f)
                    or (f not in self.restaged and self.behind_slot(f))):
                towed = self._towed(f, train, t)
                if towed is None:
                    continue  # its part is still docking behind it
                self.assigned.add(f)
                self.restaged.discard(f)
                actions.append(Action("assign", module=f, task="dock", leader=lead,
                                      rank=self.rank[f]))
                actions.append(Action("event", event="assigned", text=f"{f} docks to {lead}"
                                      + (f", towing {', '.join(towed)}" if towed else ""),
                                      data={"follower": f, "leader": lead}))
                actions.extend(Action("assign", module=m, task="follow",
                                      leader=self.leader_of[m], rank=self.rank[m])
                               for m in towed)
                if not self.parallel:
                    actions.extend(self._make_way(f))
        actions.extend(self.check_contacts(t))
        return actions

    def _towed(self, f: str, train: list[str], t: float) -> list[str] | None:
        """A part's first module ``f``, waiting with its leader standing: the modules it tows
        when it docks now — every module docked behind it (its part, and parts that docked
        to its part's tail) once its part has, or after :data:`PART_WAIT` those that have (the
        others then dock once it is in the chain) — or None: wait (one is docking into its
        train now, or its part is not complete)."""
        if not train:
            return []
        since = self.part_ready.setdefault(f, t)
        behind: list[str] = []
        rest = self.order[self.order.index(f) + 1:]
        for m in rest:  # its part, and parts docked behind it
            if m not in self.confirmed:
                break
            behind.append(m)
        nxt = rest[len(behind)] if len(behind) < len(rest) else None
        if nxt is not None and nxt in self.assigned:
            return None  # one docks into its train now
        if len(behind) >= len(train):
            return behind
        return behind if t - since >= PART_WAIT else None

    def _trailer_step(self, f: str, lead: str, gh: str) -> list[Action]:
        """Trailer ``f`` of the part ``gh`` leads: staged behind ``gh`` once that one was sent to
        its staging pose; sent to dock to ``lead`` (``gh`` or the trailer before it) once it
        waits there and ``lead`` stands behind the waiting ``gh``."""
        if gh not in self.sent or gh in self.assigned:
            return []  # (its part's first docks now: the rest dock once it stands)
        if f not in self.staged:
            self.staging[f] = self._trailer_pose(f, gh)
            return self._stage(f, lead, f"{f} stages behind {gh}")
        parked = self.waiting(gh) and (lead == gh or lead in self.confirmed)
        if not (parked and self.waiting(f)):
            return []
        self.assigned.add(f)
        self.restaged.discard(f)
        return [Action("assign", module=f, task="dock", leader=lead, rank=self.rank[f]),
                Action("event", event="assigned", text=f"{f} docks to {lead} (part of {gh})",
                       data={"follower": f, "leader": lead})]

    def _stage(self, f: str, lead: str, what: str) -> list[Action]:
        """Send ``f`` to its staging pose (for ``lead``)."""
        self.staged.add(f)
        pose = self.staging[f]
        self.sent[f] = pose
        where = self.where()
        via = (route_round(where[f], np.asarray(pose), where[self.head],
                           np.asarray(self.slots[f]))
               if self.parallel and f in self.slots and f in where and self.head in where
               else [])
        return [Action("assign", module=f, task="stage", leader=lead, pose=pose, via=via,
                       rank=self.rank[f]),
                Action("event", event="assigned",
                       text=f"{what} at ({pose[0]:.2f}, {pose[1]:.2f}) for {lead}"
                       + (", round the chain's line" if via else ""),
                       data={"follower": f, "leader": lead, "task": "stage", "pose": pose}
                       | ({"via": via} if via else {}))]

    def _make_way(self, f: str) -> list[Action]:
        """Sequential: the idle modules (not sent anywhere yet) standing in ``f``'s way in — from
        its staging pose, or from where it stands when it docks from there — to its slot
        (:func:`coordinator.assembly.in_the_way`) go to their own staging poses now, and wait
        there for their turn — standing, one would hold ``f`` or hide its leader's beacons
        for good."""
        idle = [m for m in self.order[1:] if m != f and m not in self.assigned
                and m not in self.staged and m not in self.confirmed and m not in self.gone]
        if not idle or f not in self.slots:
            return []
        robots = {m: self.config.robot_for(m) for m in idle}
        where = self.where()
        start = self.staging[f] if f in self.staged else where[f][:3]  # docking from there
        way = in_the_way(np.asarray(self.slots[f]), np.asarray(start),
                         self.config.robot_for(f), where, robots, idle,
                         staging=f in self.staged)
        return [a for m in way for a in self._stage(m, self.leader_of[m],
                                                    f"{m} makes way for {f}: stages")]

    def allowed_pairs(self) -> list[tuple[str, str]]:
        """(follower, leader) pairs whose coupling contact is exempt: every follower sent to
        dock (confirmed or still docking) with its leader, and a follower a re-plan parted
        from its old leader until their couplers are :data:`RELEASE_GAP` apart."""
        for f, lead in list(self.released):
            s, ls = self.last.get(f), self.last.get(lead)
            if s is None or ls is None:
                continue
            gap = np.hypot(*(front_coupler(np.asarray(s.q), self.config.robot_for(f))
                             - rear_coupler(np.asarray(ls.q), self.config.robot_for(lead))))
            if gap > RELEASE_GAP:
                self.released.discard((f, lead))
        return [(f, self.leader_of[f]) for f in self.order[1:] if f in self.assigned] + sorted(
            self.released)

    def check_contacts(self, t: float) -> list[Action]:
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
            self.dock_log.append(self.confirmed[f])
            return [Action("event", event="docked",
                           text=f"{f} docked to {lead}: {pos * 1000:.2f} mm, "
                                f"{math.degrees(head):.2f} deg", data=data)]
        return self.fault(f, t, "rejected", f"{f} claims docked to {lead} but is "
                          f"{pos * 1000:.1f} mm / {math.degrees(head):.2f} deg off")

    # -------------------------------------------------------------------------------------

    def ledger(self) -> dict[str, Any]:
        """The run's records so far (what the chain message carries for a coordinator that
        takes over)."""
        return {"docks": list(self.dock_log),
                "faults": list(self.faults), "collisions": list(self.collisions),
                "lost": sorted(self.lost | self.gone), "replans": list(self.replans),
                "resumes": list(self.resumes)}

    def result(self, steps: int, sim_time: float, reason: str, assembled: bool | None = None,
               **extra: Any) -> RunResult:
        """The run's outcome as far as the coordinator knows it (the ``done`` event's data);
        ``assembled`` (None: this plan's chain is complete) and the rest of ``extra`` as the
        caller knows them."""
        modules: dict[str, ModuleResult] = {}
        for mid in self.config.module_ids:
            s = self.last.get(mid)
            q = np.asarray(s.q if s is not None else self.config.module(mid).q0(), dtype=float)
            p = self.config.robot_for(mid)
            dock = self.confirmed.get(mid)
            modules[mid] = ModuleResult(
                final=FinalPose(x=float(q[0]), y=float(q[1]), psi=float(wrap(float(q[2]))),
                                phi=float(q[3])),
                docked_to=dock.leader if dock else None,
                dock_time=dock.sim_time if dock else None,
                front_coupler=[float(c) for c in front_coupler(q, p)],
                rear_coupler=[float(c) for c in rear_coupler(q, p)],
            )
        return RunResult(
            assembled=self.complete and not self.broken if assembled is None else assembled,
            reason=reason,
            chain=self.assembled_chain(),
            order=self.order,
            steps=steps,
            sim_time=sim_time,
            modules=modules,
            **self.ledger(),
            **extra,
        )
