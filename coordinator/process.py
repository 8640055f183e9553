"""The coordinator process: the zenoh hub (:mod:`coordinator.hub`), the swarm clock, membership
and the assembly (:mod:`coordinator.chain`, :mod:`coordinator.assembly`).

1. Opens the hub session (a router on ``zenoh.listen``), declares its liveliness token and
   waits — up to ``sim.join_timeout`` — until every configured module and the recorder hold
   theirs (``alive/<id>``, a liveliness subscriber with history).
2. Plans the chain (:mod:`coordinator.assembly`) and publishes it.
3. Lockstep: publishes Tick k, waits until every live module has published its state of step
   k (at most ``sim.step_timeout`` wall seconds: a module still missing is a ``stalled`` fault
   and is no longer waited for — but a link of a moving chain behind another missing one
   (:func:`waiting_behind`) waits for that one's motion and gets another ``step_timeout``),
   lets :class:`~coordinator.chain.ChainBuilder` decide, publishes its assignments and events,
   then Tick k + 1. ``sim.realtime = F > 0`` paces Tick k at
   F × wall clock. A liveliness DELETE of a module is a ``left`` fault at once; while a lost
   link of a moving chain (:func:`moving_links`) is away with its place kept, the step waits
   for it — the modules behind it wait for its motion, and its restart sends its state of the
   step.
4. Ends when the chain is complete, when a module it needs is gone, at ``sim.duration``, or on
   SIGTERM/SIGINT: publishes ``done`` (the :class:`~artpark_protocol.messages.RunResult` in its
   data: the one account of the run), waits for the others to leave (it is their hub) and
   closes.

A watchdog thread (:class:`~artpark_protocol.runtime.Watchdog`) ends the process with exit code
:data:`~artpark_protocol.runtime.EXIT_BUSY`, its main thread's stack in the log, when that
thread has been busy for :data:`BUSY_TIMEOUT` without serving the bus (an endless loop — in a
strategy of the user's, say): the launcher then restarts it like one that died.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Mapping

from artpark_protocol.config import SwarmConfig
from artpark_protocol.ids import COORDINATOR, LAUNCHER, RECORDER
from artpark_protocol.keys import KeySpace
from artpark_protocol.launch import LEAVE_TIMEOUT
from artpark_protocol.messages import (
    Assignment,
    FaultRecord,
    ModuleState,
    PhaseRecord,
    ResumeRecord,
    RunResult,
    Status,
    chain_ahead,
    rides,
)
from artpark_protocol.runtime import EXIT_BUSY, Backoff, StopFlag, Watchdog
from artpark_protocol.security import acl_config
from artpark_protocol.transport import open_session
from coordinator.chain import Action, ChainBuilder
from coordinator.hub import Hub
from coordinator.scenario import Scenario

BUSY_TIMEOUT = 5.0
"""Wall seconds the main thread may go without serving the bus (:attr:`Hub.served`) while it
uses at least half of them in CPU, before the watchdog takes it for an endless loop."""
SETTLE = 3.0
"""Wall seconds a resuming coordinator waits, after the first status reply, for the modules
still reconnecting."""
PACE_SLICE = 0.1
"""With ``sim.realtime``: the longest single sleep [s] while waiting for a step's wall time."""


LEDGER_EVENTS = frozenset({"docked", "fault", "collision", "replan", "rejoined", "resumed",
                           "undocked", "phase"})
"""Events after which the chain message (which carries the ledger) is published again."""


def riders(sent: Mapping[str, Assignment], last: Mapping[str, ModuleState]) -> set[str]:
    """The modules that move as links of a chain (:func:`~artpark_protocol.messages.rides`),
    by their last assignment ``sent`` and last state."""
    return {m for m, a in sent.items()
            if rides(a.task, m in last and last[m].docked_to is not None)}


def moving_links(sent: Mapping[str, Assignment], last: Mapping[str, ModuleState]) -> set[str]:
    """The links of a moving chain: the modules that ride (:func:`riders`) and those they ride
    behind (the head of a part that docks towing it, too)."""
    riding = riders(sent, last)
    return riding | {st.docked_to for m in riding
                     if (st := last.get(m)) is not None and st.docked_to is not None}


def waiting_behind(missing: set[str], sent: Mapping[str, Assignment],
                   last: Mapping[str, ModuleState]) -> set[str]:
    """The ``missing`` modules (no state this step) that ride (:func:`riders`) behind another
    missing one, by their last states: each waits for the motion of the module ahead of it."""
    return {m for m in missing & riders(sent, last)
            if (st := last.get(m)) is not None
            and not missing.isdisjoint(chain_ahead(st.docked_to, last))}


class Coordinator:
    """One run of the coordinator on an open hub."""

    def __init__(self, config: SwarmConfig, hub: Hub, stop: StopFlag, log: logging.Logger,
                 wait_for_launcher: bool = False, resume: bool = False) -> None:
        self.config = config
        self.hub = hub
        self.stop = stop
        self.log = log
        self.ids = config.module_ids
        self.resume = resume
        self.needed = [*self.ids, RECORDER, *([LAUNCHER] if wait_for_launcher else [])]
        """Members to wait for before the first step."""
        sup = config.supervision
        self.grace = sup.rejoin_timeout if sup.restart == "on-failure" else 0.0
        """wall seconds a lost module's place is kept for its restart"""
        self.away: dict[str, float] = {}
        """modules gone, their place kept: the wall time until which it is"""
        self.joining: set[str] = set()
        """modules back, stepped from the next step on"""
        self.recorder_given_up = False
        self.recorder_slow = False
        """the recorder did not catch up within rejoin_timeout: the clock no longer waits"""
        self.scenario: Scenario | None = None
        """the run's phases (:mod:`coordinator.scenario`), once it is under way"""
        self.taken_phases: list[PhaseRecord] = []
        """a resuming coordinator: the phases the ledger had begun"""
        self.prefill: dict[str, ModuleState] = {}
        """a resuming coordinator's first step: the states of that step the modules had made
        already (their status), which they do not send again"""

    def wait_for_members(self) -> list[str]:
        """Wait for every module, the recorder (and the launcher when asked); the ids still
        missing at the deadline."""
        needed = self.needed
        deadline = time.monotonic() + self.config.sim.join_timeout
        backoff = Backoff(cap=0.01)
        while not self.stop:
            joined, left = self.hub.membership()
            self.hub.serve_resume(0, {}, [])
            for m in joined:
                self.hub.event(0, "joined", f"{m} joined", {"module": m})
            for m in left:
                self.hub.event(0, "left", f"{m} left before the start", {"module": m})
            missing = [m for m in needed if m not in self.hub.members]
            if not missing:
                return []
            if time.monotonic() > deadline:
                return missing
            backoff.wait()
        return [m for m in needed if m not in self.hub.members]

    def publish(self, k: int, builder: ChainBuilder, actions: list[Action]) -> None:
        for a in actions:
            if a.kind == "assign":
                assert a.module is not None and a.task is not None
                if a.module not in builder.gone or a.module in self.away:  # (place kept)
                    self.hub.assign(k, a.module, a.task, a.leader, a.pose, a.rank, a.distance,
                                    a.speed, a.drive, a.via)
        for a in actions:
            if a.kind == "event":
                self.hub.event(k, a.event, a.text, a.data)
        if any(a.kind == "event" and a.event in LEDGER_EVENTS for a in actions):
            self.publish_chain(k, builder)

    def publish_chain(self, k: int, builder: ChainBuilder) -> None:
        phases = self.scenario.records() if self.scenario is not None else []
        self.hub.chain(k, builder.head, builder.links, builder.order,
                       builder.ledger() | {"phases": phases})

    def gone(self, k: int, t: float, builder: ChainBuilder, m: str, kind: str, text: str
             ) -> None:
        """Module ``m`` left or stalled: a fault; its place is kept for :attr:`grace` wall
        seconds (its restart), or it is given up at once."""
        self.publish(k, builder, builder.fault(m, t, kind, text))
        if self.grace > 0:
            self.away[m] = time.monotonic() + self.grace
            self.hub.event(k, "left", f"{m}'s place is kept {self.grace:g} s for its restart",
                           {"module": m, "kind": kind})
        else:
            self.publish(k, builder, builder.lose(m, t, kind))

    def expire(self, k: int, t: float, builder: ChainBuilder) -> None:
        """Give up the modules whose place was kept long enough."""
        now = time.monotonic()
        for m in sorted(m for m, until in self.away.items() if now > until):
            del self.away[m]
            self.publish(k, builder, builder.lose(m, t, "left"))

    def handle_membership(self, k: int, t: float, builder: ChainBuilder, live: set[str]
                          ) -> None:
        joined, left = self.hub.membership()
        for m in joined:
            if m in self.ids and m in builder.gone and m not in self.joining:
                self.away.pop(m, None)
                self.joining.add(m)
                self.publish(k, builder, builder.rejoin(m, t))
            elif m == RECORDER:
                self.hub.recorded = k  # a new recorder starts from here
                self.hub.event(k, "joined", f"{m} joined again", {"module": m})
            else:
                self.hub.event(k, "joined", f"{m} joined late; ignored", {"module": m})
        for m in left:
            live.discard(m)
            self.joining.discard(m)
            if m in self.ids and m not in builder.gone:
                self.gone(k, t, builder, m, "left", f"{m} left at step {k}")
            elif m == RECORDER:
                self.publish(k, builder, builder.fault(m, t, "left", f"{m} left at step {k}"))

    def hold_for_recorder(self, k: int, t: float, builder: ChainBuilder, live: set[str]
                          ) -> None:
        """With restarts on, a lost recorder holds the clock (no Tick) until one is back, for
        up to :attr:`grace` wall seconds: the recording then misses only what the lost one had
        not written yet."""
        if RECORDER in self.hub.members or self.grace <= 0 or self.recorder_given_up:
            return
        self.hub.event(k, "left", f"the clock holds for a recorder (up to {self.grace:g} s)",
                       {"module": RECORDER})
        self.recorder_given_up = not self._hold_clock(
            k, t, builder, live, lambda: RECORDER not in self.hub.members, self.grace,
            f"no recorder came back within {self.grace:g} s; the run goes on unrecorded",
            "lost", 0.01)

    def wait_for_recorder(self, k: int, t: float, builder: ChainBuilder, live: set[str],
                          lag: int | None = None) -> None:
        """Hold Tick ``k`` while the recorder is more than ``lag`` steps behind
        (``supervision.recorder_lag``; its :class:`~artpark_protocol.messages.Progress`), for
        up to ``supervision.rejoin_timeout`` wall seconds: what a killed recorder had not
        written yet is then bounded. A recorder that does not catch up in that time is let be
        (once). One that takes no Tick for ``sim.step_timeout`` meanwhile is hung: a
        ``stalled`` fault (its launcher kills it, and restarts it); once it is gone the clock
        holds for a recorder to come back (:meth:`hold_for_recorder`), in this step, as it does
        first for one lost before."""
        self.hold_for_recorder(k, t, builder, live)
        sup = self.config.supervision
        lag = sup.recorder_lag if lag is None else lag
        heard, since, stalled = self.hub.recorder_progress(), time.monotonic(), False

        def behind() -> bool:
            nonlocal heard, since, stalled
            if RECORDER not in self.hub.members:
                return False
            step, now = self.hub.recorder_progress(), time.monotonic()
            if step != heard:
                heard, since = step, now
            elif not stalled and now - since > self.config.sim.step_timeout:
                stalled = True
                self.publish(k, builder, builder.fault(
                    RECORDER, t, "stalled", f"the recorder took no Tick for "
                    f"{self.config.sim.step_timeout:g} s (at step {step} of {k})"))
            return k - step > lag

        if self.recorder_slow or not behind():
            return
        self.recorder_slow = not self._hold_clock(
            k, t, builder, live, behind, sup.rejoin_timeout,
            f"the recorder stayed more than {lag} steps behind for "
            f"{sup.rejoin_timeout:g} s; the clock no longer waits for it", "slow", 0.001)
        self.hold_for_recorder(k, t, builder, live)  # (it went while the clock waited)

    def riders_away(self, builder: ChainBuilder) -> list[str]:
        """The lost modules whose place is kept (restarts on) that are links of a moving chain
        (:func:`moving_links`). The modules behind one wait for its motion while it is away,
        and its restart takes again the steps its lost process missed (a rider's exactly): the
        step waits for it, so that no link of a moving chain opens."""
        if not self.away:
            return []  # (the step loop asks at every poll: mostly no one is away)
        now = time.monotonic()
        links = moving_links(self.hub.sent, builder.last)
        return [m for m, until in sorted(self.away.items()) if until > now and m in links]

    def _hold_clock(self, k: int, t: float, builder: ChainBuilder, live: set[str],
                    waiting: Callable[[], bool], timeout: float, gave_up: str, kind: str,
                    pause: float) -> bool:
        """Hold Tick ``k`` while ``waiting()`` — serving resume queries and membership
        meanwhile, every ``pause`` s — for up to ``timeout`` wall seconds; → False when it gave
        up (after the recorder fault event ``gave_up``, of ``kind``)."""
        deadline = time.monotonic() + timeout
        while not self.stop and waiting():
            if time.monotonic() > deadline:
                self.hub.event(k, "fault", gave_up, {"module": RECORDER, "kind": kind})
                return False
            self.hub.serve_resume(max(k - 1, 0), builder.last, builder.order)  # (k: not made)
            self.handle_membership(k, t, builder, live)
            self.hub.bell.wait(pause)
        return True

    def take_over(self) -> tuple[ChainBuilder, int, float] | None:
        """A resuming coordinator rebuilds the run from what the swarm knows: membership from
        liveliness, every module's status (its last state, assignment, the last chain message
        — the ledger: plan, docks, faults, losses) by query. → (builder, the step to tick
        again, the wall seconds the swarm was without a coordinator), or None when no module
        answered within ``sim.join_timeout``."""
        deadline = time.monotonic() + self.config.sim.join_timeout
        statuses: dict[str, Status] = {}
        first: float | None = None
        while not self.stop and time.monotonic() < deadline:
            self.hub.membership()
            statuses.update(self.hub.query_status(
                [m for m in self.ids if m in self.hub.members and m not in statuses]))
            chains = [st.chain for st in statuses.values() if st.chain is not None]
            lost = set(max(chains, key=lambda c: c.step).lost) if chains else set()
            expected = [m for m in self.ids if m not in lost]
            if statuses and first is None:
                first = time.monotonic()
            if statuses and all(m in statuses for m in expected):
                break
            # the members answer once reconnected; one that does not within SETTLE is gone
            # (it may be restarting too: it asks for its state once the run is taken over)
            if first is not None and time.monotonic() - first > SETTLE and all(
                    m in statuses for m in self.ids if m in self.hub.members):
                break
        with_state = {m: st for m, st in statuses.items() if st.state is not None}
        # what the others last heard of a module that has no state of its own to give
        heard: dict[str, ModuleState] = {}
        for st in statuses.values():
            for o in st.others:
                if o.module not in with_state and (o.module not in heard
                                                   or o.step > heard[o.module].step):
                    heard[o.module] = o
        chains = [st.chain for st in statuses.values() if st.chain is not None]
        if not with_state or not chains:
            return None
        chain = max(chains, key=lambda c: c.step)
        b = ChainBuilder(self.config, chain.order)
        b.started = True
        b.faults, b.collisions = list(chain.faults), list(chain.collisions)
        b.replans, b.resumes = list(chain.replans), list(chain.resumes)
        b.dock_log = list(chain.docks)
        links = set(chain.links)
        b.confirmed = {d.follower: d for d in chain.docks if (d.follower, d.leader) in links}
        b.start_linked([(f, lead) for f, lead in chain.links if f not in b.confirmed])
        self.taken_phases = list(chain.phases)
        # a module the ledger lists as lost and that does not answer stays lost if it was given
        # up (planned out, or a passive link); one whose place was still kept gets it again
        b.lost = {m for m in chain.lost if m not in with_state
                  and (m not in b.order or m in b.confirmed or m == b.head)}
        for m, st in with_state.items():
            assert st.state is not None
            b.last[m] = st.state
            a = st.assignment
            if a is not None:
                self.hub.sent[m] = a
                if a.task == "dock" and m in b.leader_of:
                    b.assigned.add(m)
                elif a.task == "stage" and m in b.leader_of:
                    b.staged.add(m)
        for m, o in heard.items():
            b.last.setdefault(m, o)
        b.lay_out()
        # a link restarting too has no status to give: in a drive its task is every link's
        # behind the module ahead of it (told in its resume reply, its restart takes again on
        # its leader's motions the steps its lost process made)
        drive = next((a for a in self.hub.sent.values() if a.task == "drive"), None)
        for m in heard:
            if drive is not None and m in b.rank and m not in self.hub.sent:
                self.hub.sent[m] = drive.model_copy(
                    update={"to": m, "leader": b.leader_of.get(m), "rank": b.rank[m]})
        # the step under way: the last Tick a member took (its status's step), which may be
        # one past its last state — it answered mid-step, a follower waiting for its leader's
        # motion — so that a link restarting too takes that step again as well
        last_step = max(max(st.step, st.state.step) for st in with_state.values()
                        if st.state is not None)
        gap = max((st.hub_lost_for or 0.0) for st in statuses.values())
        b.gone = {m for m in self.ids if m not in with_state}
        self.prefill = {m: st.state for m, st in with_state.items()
                        if st.state is not None and st.state.step == last_step}
        return b, last_step, gap

    def run(self) -> tuple[RunResult, int]:
        """The whole run → (result, exit code)."""
        sim = self.config.sim
        period = sim.control_period
        if self.resume:
            taken = self.take_over()
            if taken is None:
                what = "interrupted" if self.stop else (
                    f"no module answered within {sim.join_timeout} s: nothing to resume")
                self.log.error("%s", what)
                b = ChainBuilder(self.config, self.ids)
                return b.result(0, 0.0, "interrupted" if self.stop else "join_timeout",
                                error=what), 130 if self.stop else 1
            builder, k, gap = taken
            self.hub.recorded = k  # the recorder's progress is heard again from here
            builder.resumes.append(ResumeRecord(last_step=k, step=k, gap=gap))
            self.log.info("resumed the run at step %d after %.1f s without a coordinator; "
                          "chain plan: %s", k, gap, " <- ".join(builder.order))
            self.publish(k, builder, [Action(
                "event", event="resumed",
                text=f"coordinator resumed the run at step {k} after {gap:.1f} s",
                data={"step": k, "gap": gap})])
            self.scenario = Scenario(self.config, builder=builder, ledger=self.taken_phases)
            for m in sorted(builder.gone - builder.lost):
                self.gone(k, k * period, builder, m, "left", f"{m} did not come back")
        else:
            # planned from the config's start poses while the members start up (the plan's
            # least-travel assignment loads scipy.optimize: a resuming coordinator needs it
            # only when it plans anew)
            scenario = Scenario(self.config)
            missing = self.wait_for_members()
            if missing:
                what = "interrupted" if self.stop else (
                    f"{', '.join(missing)} did not join within {sim.join_timeout} s")
                self.log.error("%s", what)
                b = ChainBuilder(self.config, self.ids)
                b.faults.extend(FaultRecord(module=m, sim_time=0.0, kind="missing")
                                for m in missing)
                result = b.result(0, 0.0, "interrupted" if self.stop else "join_timeout",
                                  error=what)
                self.hub.event(0, "timeout", what, {"missing": missing})
                return result, 130 if self.stop else 1
            self.scenario = scenario
            builder = self.scenario.builder
            self.log.info("chain plan: %s", " <- ".join(builder.order))
            self.publish_chain(0, builder)
            k = 0
        live = {m for m in self.ids if m in self.hub.members and m not in builder.gone}
        reason = "timeout"
        wall0 = time.monotonic() - k * period / sim.realtime if sim.realtime > 0 else (
            time.monotonic())
        backoff = Backoff(bell=self.hub.bell)
        got: dict[str, ModuleState] = {}
        while True:
            t = k * period
            self.wait_for_recorder(k, t, builder, live)
            live |= self.joining
            self.joining.clear()
            if sim.realtime > 0:
                due = wall0 + t / sim.realtime
                while not self.stop and (delay := due - time.monotonic()) > 0:
                    self.hub.serve_resume(max(k - 1, 0), builder.last, builder.order)
                    time.sleep(min(delay, PACE_SLICE))  # a signal is seen within a slice
            got, self.prefill = self.prefill, {}
            self.hub.tick(k, builder.latest(k))
            deadline = time.monotonic() + sim.step_timeout
            behind: set[str] = set()
            while not self.stop:
                self.hub.drain_states(k, got, builder.last)
                self.hub.serve_resume(k, builder.last, builder.order)
                self.handle_membership(k, t, builder, live)
                # a rider lost and back in this step is waited for too: its restart sends
                # the state of this step (and the modules behind it wait for its motion)
                back: set[str] = set()
                if self.joining:
                    back = self.joining & riders(self.hub.sent, builder.last)
                if self.riders_away(builder):  # (then the usual time once it is back)
                    deadline = time.monotonic() + sim.step_timeout
                elif live.issubset(got) and back.issubset(got):
                    break
                if time.monotonic() > deadline:
                    missing = live - set(got)
                    # the links waiting for the motion of one ahead of them get another
                    # step_timeout, once: it is stalled (killed, and maybe restarted) first
                    behind = (set() if behind else
                              waiting_behind(missing, self.hub.sent, builder.last))
                    for m in sorted(missing - behind):
                        live.discard(m)
                        self.gone(k, t, builder, m, "stalled",
                                  f"{m} sent no state for step {k} within {sim.step_timeout} s")
                    # a link stalled with its place kept is waited for as a killed one is: its
                    # restart sends the state of this step (else its state stays its last one
                    # in this step's record, a step behind the chain)
                    if not behind and not self.riders_away(builder):
                        break
                    deadline = time.monotonic() + sim.step_timeout
                backoff.wait()
            backoff.reset()
            if self.stop:
                reason = "interrupted"
                break
            for m in sorted(m for m in got if m in builder.gone and m not in live
                            and m not in self.joining and m in self.hub.members):
                self.away.pop(m, None)  # stalled, and stepping again (a link came back)
                self.joining.add(m)
                self.publish(k, builder, builder.rejoin(m, t))
            self.expire(k, t, builder)
            actions = self.scenario.step(k, t, got)
            builder = self.scenario.builder  # (a new phase may plan anew)
            self.publish(k, builder, actions)
            if self.scenario.done:
                self.wait_for_kept(k, t, builder, live)
                reason = ("assembled" if self.scenario.assembled else "completed"
                          if self.scenario.ok else "fault" if builder.broken else "phase_failed")
                break
            if k + 1 >= sim.max_steps:
                self.hub.event(k, "timeout", f"duration limit {sim.duration} s reached",
                               {"duration": sim.duration})
                break
            k += 1
        # the recorder takes the last Tick before done (a hung one is stalled, and replaced;
        # a lost one is waited for): a recorder lost after done loses its unwritten tail
        self.wait_for_recorder(k, k * period, builder, live, lag=0)
        sc = self.scenario
        result = builder.result(k + 1, k * period, reason, assembled=sc.assembled, ok=sc.ok,
                                phases=sc.records(), error=sc.failed,
                                loop_wall_time=time.monotonic() - wall0)
        code = 0 if result.ok else (130 if reason == "interrupted" else 1)
        return result, code

    def wait_for_kept(self, k: int, t: float, builder: ChainBuilder, live: set[str]) -> None:
        """The scenario over, the run still waits for the modules whose place is kept (a
        restart under way; no Tick, as while the clock holds), each until it is back or its
        place is given up: one that comes back ends the run in it, not lost."""
        if not self.away:
            return
        self.hub.event(k, "left", f"the run ends once {', '.join(sorted(self.away))} "
                                  f"is back or given up", {"modules": sorted(self.away)})
        while not self.stop and self.away:
            self.hub.serve_resume(k, builder.last, builder.order)
            self.handle_membership(k, t, builder, live)
            self.expire(k, t, builder)
            self.hub.bell.wait(0.01)

    def wait_for_leaving(self) -> None:
        """After ``done``: the hub stays until the others have left (or LEAVE_TIMEOUT)."""
        deadline = time.monotonic() + LEAVE_TIMEOUT
        backoff = Backoff(cap=0.01)
        while time.monotonic() < deadline:
            self.hub.membership()
            if not (self.hub.members - {COORDINATOR, LAUNCHER}):
                return
            backoff.wait()
        self.log.warning("still connected after %.0f s: %s", LEAVE_TIMEOUT,
                         ", ".join(sorted(self.hub.members)))


def main(config: SwarmConfig, *, wait_for_launcher: bool = False, resume: bool = False,
         log: logging.Logger | None = None) -> int:
    """Run the coordinator; the exit code (0 assembled, 1 not, 130 interrupted)."""
    import zenoh

    log = log or logging.getLogger(COORDINATOR)
    stop = StopFlag.install()
    try:
        session = open_session(config.zenoh, hub=True,
                               acl=acl_config(KeySpace(config.swarm), config.module_ids))
    except zenoh.ZError as exc:
        log.error("cannot open the hub on %s: %s", ", ".join(config.zenoh.listen), exc)
        return 1
    def stuck(text: str) -> None:
        log.error("main thread %s", text)
        os._exit(EXIT_BUSY)  # (no clean-up: it would wait on the main thread)

    with session:
        hub = Hub(config, session, log)
        Watchdog(lambda: hub.served, BUSY_TIMEOUT, stuck).start()  # (a daemon: ends with us)
        coord = Coordinator(config, hub, stop, log, wait_for_launcher, resume)
        try:
            result, code = coord.run()
        except Exception as exc:  # noqa: BLE001 - report, publish done, close the hub
            log.exception("coordinator failed")
            result, code = RunResult(assembled=False, reason="error", error=str(exc)), 1
        result.dropped = hub.drops.count
        log.info("states: %s", hub.drops.summary())
        hub.event(max(result.steps - 1, 0), "done", result.reason, result.model_dump(mode="json"))
        log.info("done: %s, chain %s", result.reason, result.chain)
        coord.wait_for_leaving()
        hub.close()
    return code
