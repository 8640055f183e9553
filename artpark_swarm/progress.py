"""What ``up`` shows while a run goes: a live table, fed from the bus.

:class:`Progress` takes decoded bus messages and keeps one row per module (phase, target, e,
heading error), the scenario's phase under way (from the coordinator's ``phase`` events: the
title's second line, e.g. "phase 2/4 disperse", then "phase 2/4 disperse ok" or "... FAILED"
once it ended) and the last coordinator events; :meth:`Progress.table` renders it with rich.
Text from the bus is shown as plain text, never interpreted as markup. :class:`Listener` is the
launcher's zenoh client: a ring channel for the chatty keys (it can never slow the swarm down),
a FIFO for the coordinator's events, whose last one — ``done`` — carries the run's result, and
a liveliness token that the coordinator waits for before its first step (so the launcher hears
the whole run). Every payload is checked for sense before it reaches the table
(:meth:`Progress.take`, :func:`artpark_protocol.checks.checked`); the first drop of each kind
becomes a line, the rest are counted (:attr:`Progress.drops`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from artpark_protocol.checks import Bounds, checked
from artpark_protocol.config import SwarmConfig
from artpark_protocol.ids import COORDINATOR, LAUNCHER, RECORDER
from artpark_protocol.keys import KeySpace
from artpark_protocol.messages import (
    Chain,
    Event,
    Header,
    ModuleState,
    PhaseRecord,
    Telemetry,
    kind_of,
)
from artpark_protocol.runtime import DropCounter
from artpark_protocol.transport import open_session

EVENT_LINES = 6
"""Coordinator events kept under the table."""
PRE_START_EVENTS = ("joined", "left", "timeout", "done")
"""Coordinator events that may come before the run is under way."""


@dataclass
class Row:
    """One module in the live table."""

    phase: str = "-"
    leader: str | None = None
    docked_to: str | None = None
    e: float = math.nan
    heading_error: float = math.nan


@dataclass
class Progress:
    """What the live table shows, updated from the bus."""

    config: SwarmConfig
    rows: dict[str, Row] = field(default_factory=dict)
    step: int = 0
    sim_time: float = 0.0
    chain: list[str] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)
    done: Event | None = None
    """the coordinator's ``done`` event, once seen"""
    drops: DropCounter = field(default_factory=lambda: DropCounter(None))
    """the payloads :meth:`take` dropped, by kind"""
    joined: set[str] = field(default_factory=set)
    """members the coordinator announced as joined (modules, the recorder) ..."""
    left: set[str] = field(default_factory=set)
    """... and as gone again"""
    started: bool = False
    """the run is under way: the coordinator published its chain plan (or anything after it)"""
    last_chain: Chain | None = None
    """the latest chain message (the plan and the run's ledger)"""
    stalled: list[str] = field(default_factory=list)
    """modules (and the recorder) the coordinator reported stalled, not yet taken
    (:meth:`take_stalled`)"""
    scenario_phase: str = ""
    """the scenario's phase as the latest ``phase`` event told it ("": none heard), e.g.
    ``phase 2/4 disperse``, ``phase 2/4 disperse ok``"""
    _bounds: Bounds = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for m in self.config.module_ids:
            self.rows[m] = Row()
        self._bounds = Bounds.of(self.config)

    def take(self, key: str, payload: bytes | str) -> str | None:
        """Take one payload from the bus: decoded and checked, then :meth:`on`; a line worth
        printing (a coordinator event, the first drop of a kind), or None."""
        try:
            msg = checked(key, payload, self._bounds)
        except ValueError as exc:
            if self.drops.reject(key, exc):
                what = self.drops.describe(key, str(exc), kind_of(exc))
                return f"[launcher] {what} (further drops of that kind are counted)"
            return None
        return self.on(msg)

    def on(self, msg: Header) -> str | None:
        """Take one message (already checked); a line worth printing (coordinator events), or
        None."""
        if isinstance(msg, Chain | ModuleState | Telemetry) or (
                isinstance(msg, Event) and msg.module == COORDINATOR
                and msg.kind not in PRE_START_EVENTS):
            self.started = True
        if isinstance(msg, Event) and msg.module == COORDINATOR and msg.kind in ("joined", "left"):
            member = msg.data.get("module")
            if isinstance(member, str):
                (self.joined if msg.kind == "joined" else self.left).add(member)
        if isinstance(msg, ModuleState) and msg.module in self.rows:
            r = self.rows[msg.module]
            r.phase, r.leader, r.docked_to = msg.phase, msg.leader, msg.docked_to
            self.step, self.sim_time = max(self.step, msg.step), max(self.sim_time, msg.sim_time)
        elif isinstance(msg, Telemetry) and msg.module in self.rows:
            r = self.rows[msg.module]
            r.e, r.heading_error = msg.truth.e, msg.truth.heading_error
        elif isinstance(msg, Chain):
            self.chain = [msg.head or "", *(f for f, _ in msg.links)]
            if self.last_chain is None or msg.step >= self.last_chain.step:
                self.last_chain = msg
        elif isinstance(msg, Event) and msg.module == COORDINATOR:
            if msg.kind == "done":
                self.done = msg
            if msg.kind == "phase":
                self._take_phase(msg)
            if msg.kind == "fault" and msg.data.get("kind") == "stalled":
                m = msg.data.get("module")
                if isinstance(m, str) and (m in self.rows or m == RECORDER):
                    self.stalled.append(m)
            line = f"[{msg.sim_time:7.2f} s] {msg.kind}: {msg.text}"
            self.lines = (self.lines + [line])[-EVENT_LINES:]
            return line
        return None

    def _take_phase(self, msg: Event) -> None:
        """The phase a ``phase`` event begins or ends (data that is no phase record: none)."""
        try:
            rec = PhaseRecord.model_validate(msg.data)
        except ValueError:
            return
        text = f"phase {rec.index + 1}/{len(self.config.phases())} {rec.kind}"
        if rec.ok is not None:
            text += " ok" if rec.ok else " FAILED"
        self.scenario_phase = text

    def take_stalled(self) -> list[str]:
        """The modules (and the recorder) reported stalled since the last call."""
        out, self.stalled = self.stalled, []
        return out

    def table(self) -> Any:
        """The live table (a rich Table); bus text is rendered literally."""
        from rich.table import Table
        from rich.text import Text

        title = f"swarm {self.config.swarm} — step {self.step}, t = {self.sim_time:.2f} s"
        if self.scenario_phase:
            title += f"\n{self.scenario_phase}"  # a line of its own: no wrap mid-phrase
        t = Table(title=Text(title),
                  caption=Text("\n".join(self.lines)) if self.lines else None,
                  caption_justify="left")
        for col in ("module", "phase", "target", "e [m]", "heading err [deg]"):
            t.add_column(Text(col), justify="right" if "[" in col else "left")
        for m, r in self.rows.items():
            e, h = r.e, r.heading_error
            t.add_row(Text(m), Text(r.phase), Text(r.leader or "-"),
                      "-" if not math.isfinite(e) else f"{e:.3f}",
                      "-" if not math.isfinite(h) else f"{math.degrees(h):.2f}")
        return t


class Listener:
    """The launcher's view of the bus (a zenoh client); :meth:`close` it."""

    RING = 4096

    def __init__(self, config: SwarmConfig, credentials: Path | None,
                 telemetry: bool = True) -> None:
        import zenoh

        self.keys = KeySpace(config.swarm)
        self.session = open_session(config.zenoh.model_copy(
            update={"mode": "client", "credentials": credentials}))
        self.events = self.session.declare_subscriber(self.keys.coordinator_event,
                                                      zenoh.handlers.FifoChannel(1 << 14))
        # what the table shows, not the clock or the chains' motions: the coordinator's word,
        # the modules' states, events and (``telemetry``: for the table's e and heading error,
        # the largest messages of a step) telemetry
        chatty = [self.keys.coordinator_all, self.keys.states, self.keys.module_events]
        if telemetry:
            chatty.append(self.keys.telemetries)
        self.chatter = [self.session.declare_subscriber(key, zenoh.handlers.RingChannel(self.RING))
                        for key in chatty]
        self.token = self.session.liveliness().declare_token(self.keys.alive(LAUNCHER))
        self.hub = self.session.liveliness().declare_subscriber(
            self.keys.alive(COORDINATOR), zenoh.handlers.FifoChannel(64), history=True)
        self._put = zenoh.SampleKind.PUT
        self.hub_lost_at: float | None = None
        """[unix s] when the coordinator's token went (its hub closed, crashed or stopped
        answering: zenoh's lease), None while it is there"""

    def drain(self, progress: Progress, limit: int = 2000) -> list[str]:
        """Feed what arrived to ``progress``: the lines worth printing."""
        while (a := self.hub.try_recv()) is not None:
            self.hub_lost_at = None if a.kind == self._put else time.time()
        lines: list[str] = []
        subs = [(self.events, False)] + [(sub, True) for sub in self.chatter]
        for sub, skip_events in subs:
            for _ in range(limit):
                s = sub.try_recv()
                if s is None:
                    break
                key = str(s.key_expr)
                if skip_events and key == self.keys.coordinator_event:
                    continue  # seen through the FIFO
                line = progress.take(key, s.payload.to_bytes())
                if line:
                    lines.append(line)
        return lines

    def close(self) -> None:
        self.hub.undeclare()
        self.token.undeclare()
        for sub in self.chatter:
            sub.undeclare()
        self.events.undeclare()
        self.session.close()
