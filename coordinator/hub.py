"""The coordinator's zenoh side: its publishers and subscribers, and membership.

The hub session is a zenoh router (:func:`artpark_protocol.transport.open_session` with
``hub=True``) that every other process connects to. Membership is read from liveliness tokens
(``alive/<member>``, a subscriber with history, so those declared before the hub listened count
too). Every state is checked for sense (:mod:`artpark_protocol.checks`) and passes the
:class:`~coordinator.gate.StateGate` (its step, its motion) before it counts.
"""

from __future__ import annotations

import logging
from typing import Any

from artpark_protocol.checks import Bounds, checked
from artpark_protocol.config import SwarmConfig
from artpark_protocol.ids import COORDINATOR
from artpark_protocol.keys import ALIVE, KeySpace
from artpark_protocol.messages import (
    Assignment,
    Chain,
    Event,
    ModuleState,
    Resume,
    Status,
    Task,
    Tick,
    encode,
)
from artpark_protocol.runtime import Doorbell, DropCounter
from coordinator.gate import StateGate

FIFO_CAPACITY = 1 << 16
STATUS_TIMEOUT = 3.0
"""Wall seconds a resuming coordinator waits for the modules' status replies."""


class Hub:
    """Publishers, subscribers and membership of the coordinator on an open ``session``."""

    def __init__(self, config: SwarmConfig, session: Any, log: logging.Logger) -> None:
        import zenoh

        self.zenoh = zenoh
        self.config = config
        self.swarm = config.swarm
        self.keys = KeySpace(config.swarm)
        self.log = log
        fifo = zenoh.handlers.FifoChannel
        block = zenoh.CongestionControl.BLOCK
        self.states = session.declare_subscriber(self.keys.states, fifo(FIFO_CAPACITY))
        self.alive = session.liveliness().declare_subscriber(self.keys.alive_all, fifo(1024),
                                                             history=True)
        self.pub_clock = session.declare_publisher(self.keys.clock, congestion_control=block)
        self.pub_event = session.declare_publisher(self.keys.coordinator_event,
                                                   congestion_control=block)
        self.pub_chain = session.declare_publisher(self.keys.chain, congestion_control=block)
        self.pub_assign = {m: session.declare_publisher(self.keys.assign(m),
                                                        congestion_control=block)
                           for m in config.module_ids}
        self.resume_q = session.declare_queryable(self.keys.resume_all, fifo(256))
        self.progress = session.declare_subscriber(self.keys.progress, fifo(256))
        self.bell = Doorbell()
        """rung by every state and every progress of the recorder: what the clock waits for"""
        session.declare_subscriber(self.keys.states, self.bell.ring)
        session.declare_subscriber(self.keys.progress, self.bell.ring)
        self.recorded = -1
        """the last step the recorder said it has taken (:meth:`recorder_progress`)"""
        self.session = session
        self.sent: dict[str, Assignment] = {}
        """the last assignment sent to each module"""
        self.members: set[str] = set()
        self.served = 0
        """times the main loop served the bus (:meth:`membership`, :meth:`serve_resume`), which
        every one of its loops does each time round: the watchdog's sign of progress"""
        self.drops = DropCounter(log)
        self.bounds = Bounds.of(config)
        self.gate = StateGate(self.bounds)
        self.token = session.liveliness().declare_token(self.keys.alive(COORDINATOR))

    def header(self, k: int) -> dict[str, Any]:
        return {"swarm": self.swarm, "module": COORDINATOR, "step": k,
                "sim_time": k * self.config.sim.control_period}

    def event(self, k: int, kind: str, text: str, data: dict[str, Any] | None = None) -> None:
        if text:
            self.log.info("[%d] %s: %s", k, kind, text)
        self.pub_event.put(encode(Event(**self.header(k), kind=kind, text=text,
                                        data=data or {})))

    def tick(self, k: int, states: list[ModuleState]) -> None:
        """Tick ``k``, carrying ``states`` (the latest counted of every module: how the
        modules hear of each other)."""
        self.pub_clock.put(encode(Tick(**self.header(k), states=states)))

    def assign(self, k: int, module: str, task: Task, leader: str | None,
               pose: list[float] | None = None, rank: int = 0, distance: float | None = None,
               speed: float | None = None, drive: int | None = None,
               via: list[list[float]] | None = None) -> None:
        a = Assignment(**self.header(k), to=module, task=task, leader=leader, pose=pose,
                       via=via or [], rank=rank, distance=distance, speed=speed, drive=drive)
        self.sent[module] = a
        self.pub_assign[module].put(encode(a))

    def chain(self, k: int, head: str, links: list[tuple[str, str]], order: list[str],
              ledger: dict[str, Any] | None = None) -> None:
        self.pub_chain.put(encode(Chain(**self.header(k), head=head, links=links, order=order,
                                        **(ledger or {}))))

    def serve_resume(self, k: int, last: dict[str, ModuleState], order: list[str]) -> None:
        """Answer the queued resume queries of restarted modules: each its last state as the
        coordinator has it (None before the run), its last assignment, the plan; stamped with
        step ``k``, the last step the swarm has made or is making (a restarted link of a moving
        chain takes its steps again up to it)."""
        self.served += 1
        while (query := self.resume_q.try_recv()) is not None:
            with query:
                try:
                    key = self.keys.parse(str(query.key_expr))
                except ValueError:
                    continue
                m = key.member
                if m is None or m not in self.pub_assign:
                    continue
                reply = Resume(**self.header(k), to=m, state=last.get(m),
                               assignment=self.sent.get(m), order=order)
                query.reply(self.keys.resume(m), encode(reply))

    def query_status(self, modules: list[str], timeout: float = STATUS_TIMEOUT
                     ) -> dict[str, Status]:
        """A resuming coordinator asks ``modules`` for their status, each on its own key (the
        access-control list lets a query through on a module's own key only, not on a
        wildcard): the replies that make sense, by module."""
        pending = [(m, self.session.get(self.keys.status(m), timeout=timeout)) for m in modules]
        out: dict[str, Status] = {}
        for m, replies in pending:
            for reply in replies:
                if reply.ok is None:
                    continue
                key = str(reply.ok.key_expr)
                try:
                    msg = checked(key, reply.ok.payload.to_bytes(), self.bounds)
                except ValueError as exc:
                    self.drops.reject(key, exc)
                    continue
                if isinstance(msg, Status) and msg.module == m:
                    out[m] = msg
        return out

    def membership(self) -> tuple[list[str], list[str]]:
        """Drain liveliness changes: (joined, left) member ids."""
        self.served += 1
        joined, left = [], []
        while (s := self.alive.try_recv()) is not None:
            try:
                k = self.keys.parse(str(s.key_expr))
            except ValueError:
                continue
            if k.topic != ALIVE or k.member is None:
                continue
            if s.kind == self.zenoh.SampleKind.PUT:
                if k.member not in self.members:
                    self.members.add(k.member)
                    joined.append(k.member)
            elif k.member in self.members:
                self.members.discard(k.member)
                left.append(k.member)
        return joined, left

    def drain_states(self, k: int, got: dict[str, ModuleState],
                     previous: dict[str, ModuleState]) -> None:
        """Decode and check queued states; :class:`~coordinator.gate.StateGate` admits into
        ``got`` those of step ``k`` each module can have reached from its state in ``previous``
        (the last one used)."""
        for early, exc in self.gate.begin(k, got, previous):
            self.drops.reject(self.keys.state(early.module), exc)
        while (s := self.states.try_recv()) is not None:
            key = str(s.key_expr)
            try:
                msg = checked(key, s.payload.to_bytes(), self.bounds)
                assert isinstance(msg, ModuleState)
                self.gate.take(k, msg, got, previous)
            except ValueError as exc:
                self.drops.reject(key, exc)

    def recorder_progress(self) -> int:
        """Drain the recorder's progress messages → the last step it has taken (-1: none
        heard yet)."""
        while (s := self.progress.try_recv()) is not None:
            key = str(s.key_expr)
            try:
                msg = checked(key, s.payload.to_bytes(), self.bounds)
            except ValueError as exc:
                self.drops.reject(key, exc)
                continue
            self.recorded = max(self.recorded, msg.step)
        return self.recorded

    def close(self) -> None:
        self.resume_q.undeclare()
        self.token.undeclare()
