"""The coordinator process: the zenoh hub (:mod:`coordinator.hub`), the swarm clock, membership
and the assembly (:mod:`coordinator.chain`, :mod:`coordinator.assembly`).

1. Opens the hub session (a router on ``zenoh.listen``), declares its liveliness token and
   waits — up to ``sim.join_timeout`` — until every configured module and the recorder hold
   theirs (``alive/<id>``, a liveliness subscriber with history).
2. Plans the chain (:mod:`coordinator.assembly`) and publishes it.
3. Lockstep: publishes Tick k, waits until every live module has published its state of step
   k (at most ``sim.step_timeout`` wall seconds: a module still missing is a ``stalled`` fault
   and is no longer waited for), lets :class:`~coordinator.chain.ChainBuilder` decide, publishes
   its assignments and events, then Tick k + 1. ``sim.realtime = F > 0`` paces Tick k at
   F × wall clock. A liveliness DELETE of a module is a ``left`` fault at once.
4. Ends when the chain is complete, when a module it needs is gone, at ``sim.duration``, or on
   SIGTERM/SIGINT: publishes ``done`` (the :class:`~artpark_protocol.messages.RunResult` in its
   data: the one account of the run), waits for the others to leave (it is their hub) and
   closes.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from artpark_protocol.config import SwarmConfig
from artpark_protocol.ids import COORDINATOR, LAUNCHER, RECORDER
from artpark_protocol.keys import KeySpace
from artpark_protocol.messages import FaultRecord, ModuleState, RunResult
from artpark_protocol.runtime import Backoff, StopFlag
from artpark_protocol.security import acl_config
from artpark_protocol.transport import open_session
from coordinator.assembly import plan_chain
from coordinator.chain import Action, ChainBuilder
from coordinator.hub import Hub

LEAVE_TIMEOUT = 10.0
"""Wall seconds the coordinator, after ``done``, waits for the others to leave."""
PACE_SLICE = 0.1
"""With ``sim.realtime``: the longest single sleep [s] while waiting for a step's wall time."""


class Coordinator:
    """One run of the coordinator on an open hub."""

    def __init__(self, config: SwarmConfig, hub: Hub, stop: StopFlag, log: logging.Logger,
                 wait_for_launcher: bool = False) -> None:
        self.config = config
        self.hub = hub
        self.stop = stop
        self.log = log
        self.ids = config.module_ids
        self.needed = [*self.ids, RECORDER, *([LAUNCHER] if wait_for_launcher else [])]
        """Members to wait for before the first step."""

    def wait_for_members(self) -> list[str]:
        """Wait for every module, the recorder (and the launcher when asked); the ids still
        missing at the deadline."""
        needed = self.needed
        deadline = time.monotonic() + self.config.sim.join_timeout
        backoff = Backoff(cap=0.01)
        while not self.stop:
            joined, left = self.hub.membership()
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

    def plan(self) -> list[str]:
        a = self.config.assembly
        q0 = {m: np.asarray(self.config.module(m).q0()) for m in self.ids}
        robots = {m: self.config.robot_for(m) for m in self.ids}
        staging = (a.staging.back, a.staging.side) if a.strategy == "parallel" else None
        return plan_chain(self.ids, q0, robots, self.config.robot, a.head, a.order, staging)

    def publish(self, k: int, builder: ChainBuilder, actions: list[Action]) -> None:
        for a in actions:
            if a.kind == "assign":
                assert a.module is not None and a.task is not None
                if a.module not in builder.gone:
                    self.hub.assign(k, a.module, a.task, a.leader, a.pose, a.rank)
        for a in actions:
            if a.kind == "event":
                self.hub.event(k, a.event, a.text, a.data)
        if any(a.kind == "event" and a.event == "docked" for a in actions):
            self.publish_chain(k, builder)

    def publish_chain(self, k: int, builder: ChainBuilder) -> None:
        self.hub.chain(k, builder.head, builder.links, builder.order)

    def handle_membership(self, k: int, t: float, builder: ChainBuilder, live: set[str]
                          ) -> None:
        joined, left = self.hub.membership()
        for m in joined:
            self.hub.event(k, "joined", f"{m} joined late; ignored", {"module": m})
        for m in left:
            live.discard(m)
            if m in self.ids or m == RECORDER:
                self.publish(k, builder, builder.fault(m, t, "left", f"{m} left at step {k}"))

    def run(self) -> tuple[RunResult, int]:
        """The whole run → (result, exit code)."""
        sim = self.config.sim
        period = sim.control_period
        missing = self.wait_for_members()
        if missing:
            what = "interrupted" if self.stop else (
                f"{', '.join(missing)} did not join within {sim.join_timeout} s")
            self.log.error("%s", what)
            b = ChainBuilder(self.config, self.ids)
            b.faults.extend(FaultRecord(module=m, sim_time=0.0, kind="missing") for m in missing)
            result = b.result(0, 0.0, "interrupted" if self.stop else "join_timeout", error=what)
            self.hub.event(0, "timeout", what, {"missing": missing})
            return result, 130 if self.stop else 1
        order = self.plan()
        builder = ChainBuilder(self.config, order)
        self.log.info("chain plan: %s", " <- ".join(order))
        self.publish_chain(0, builder)
        live = {m for m in self.ids if m in self.hub.members}
        reason = "timeout"
        k = 0
        wall0 = time.monotonic()
        backoff = Backoff()
        got: dict[str, ModuleState] = {}
        while True:
            t = k * period
            if sim.realtime > 0:
                due = wall0 + t / sim.realtime
                while not self.stop and (delay := due - time.monotonic()) > 0:
                    time.sleep(min(delay, PACE_SLICE))  # a signal is seen within a slice
            got = {}
            self.hub.tick(k)
            deadline = time.monotonic() + sim.step_timeout
            while not self.stop:
                self.hub.drain_states(k, got, builder.last)
                self.handle_membership(k, t, builder, live)
                if live.issubset(got):
                    break
                if time.monotonic() > deadline:
                    for m in sorted(live - set(got)):
                        live.discard(m)
                        self.publish(k, builder, builder.fault(
                            m, t, "stalled", f"{m} sent no state for step {k} within "
                                             f"{sim.step_timeout} s"))
                    break
                backoff.wait()
            backoff.reset()
            if self.stop:
                reason = "interrupted"
                break
            self.publish(k, builder, builder.step(k, t, got))
            if builder.complete and not builder.broken:
                reason = "assembled"
                break
            if builder.broken:
                reason = "fault"
                break
            if k + 1 >= sim.max_steps:
                self.hub.event(k, "timeout", f"duration limit {sim.duration} s reached",
                               {"duration": sim.duration})
                break
            k += 1
        result = builder.result(k + 1, k * period, reason,
                                loop_wall_time=time.monotonic() - wall0)
        code = 0 if result.assembled else (130 if reason == "interrupted" else 1)
        return result, code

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


def main(config: SwarmConfig, *, wait_for_launcher: bool = False,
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
    with session:
        hub = Hub(config, session, log)
        coord = Coordinator(config, hub, stop, log, wait_for_launcher)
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
