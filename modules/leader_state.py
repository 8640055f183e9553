"""The latest states of the other modules, as a module process receives them.

Two ways in, one set of checks. The current leader's states are decoded as they arrive (garbage
is dropped at once): the camera needs them every step. Every other module's are kept raw, a
few each, and decoded lazily — only when asked (:meth:`StateCache.others_at_or_before`, or when
that module becomes the leader), only the payloads that came since the last ask (in lockstep
one per module: its newest) — so a module's loop stays cheap however many modules the swarm
has. A decoded state is checked for sense (:func:`artpark_protocol.checks.check`: finite,
within reach of the module's start, ...), must come after the last one taken from that module
(one state per step, in order) and may be at most one step ahead of the module's own clock
(:attr:`StateCache.now`) when it is decoded: a forged state can neither poison the sensors with
NaN nor push the real ones out of the cache. The module's own states (``me``), which the bus
echoes back, are not kept.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np

from artpark_protocol.checks import STALE, UNKNOWN_ID, Bounds, check_not_ahead, checked
from artpark_protocol.keys import KeySpace
from artpark_protocol.messages import ModuleState, Rejected


def _latest(taken: deque[ModuleState], step: int) -> ModuleState | None:
    """The state of the latest step <= ``step`` among ``taken`` (None: none)."""
    best = None
    for msg in taken:
        if msg.step <= step and (best is None or msg.step > best.step):
            best = msg
    return best


class StateCache:
    """Recent states of every module of ``modules`` but ``me``; ``dropped(key, error)`` hears of
    each payload that is dropped (unknown module, undecodable, senseless for ``bounds``)."""

    def __init__(self, keys: KeySpace, modules: list[str],
                 dropped: Callable[[str, ValueError], None], bounds: Bounds,
                 depth: int = 4, *, me: str | None = None) -> None:
        self.keys = keys
        self.dropped = dropped
        self.bounds = bounds
        self.me = me
        self.leader: str | None = None
        self.now = -1
        """the last step the module stepped (−1: none yet)"""
        self.raw: dict[str, deque[bytes]] = {m: deque(maxlen=depth) for m in modules if m != me}
        """payloads not decoded yet, per module, oldest first"""
        self.taken: dict[str, deque[ModuleState]] = {m: deque(maxlen=depth) for m in self.raw}
        """decoded and checked states, per module, in step order"""

    @property
    def states(self) -> deque[ModuleState]:
        """The leader's checked states, in step order (empty without a leader)."""
        return self.taken[self.leader] if self.leader in self.taken else deque()

    def _decode(self, module: str, payload: bytes) -> None:
        key = self.keys.state(module)
        taken = self.taken[module]
        try:
            msg = checked(key, payload, self.bounds)
            assert isinstance(msg, ModuleState)
            check_not_ahead(msg, self.now)
            if taken and msg.step <= taken[-1].step:
                raise Rejected(STALE, f"state of step {msg.step} after one of step "
                                      f"{taken[-1].step}")
        except ValueError as exc:
            self.dropped(key, exc)
            return
        taken.append(msg)

    def _settle(self, module: str) -> None:
        """Decode what came from ``module`` since the last time, oldest first."""
        raw = self.raw[module]
        while raw:
            self._decode(module, raw.popleft())

    def add(self, module: str, payload: bytes) -> None:
        """One state payload published on ``module``'s state key."""
        if module == self.me:
            return  # its own state, echoed by the bus
        if module not in self.raw:
            self.dropped(self.keys.state(module),
                         Rejected(UNKNOWN_ID, f"unknown module {module!r}"))
        elif module == self.leader:
            self._decode(module, payload)
        else:
            self.raw[module].append(payload)

    def follow(self, leader: str | None) -> None:
        """Switch to a new leader: decode what is known of it."""
        if leader == self.leader:
            return
        self.leader = leader
        if leader is not None and leader in self.raw:
            self._settle(leader)

    def at_or_before(self, step: int) -> np.ndarray | None:
        """The leader's truth q (4,) at the latest step <= ``step`` (None: none known)."""
        best = _latest(self.states, step)
        return None if best is None else np.asarray(best.q, dtype=float)

    def others_at_or_before(self, step: int) -> dict[str, np.ndarray]:
        """Every other module's truth q (4,) [x, y, ψ, φ] (world) at its latest checked step
        <= ``step``, by module id in the config's order; the leader included, ``me`` not, a
        module of which nothing is known yet left out. Decodes the payloads that came since the
        last call (:meth:`add` kept them raw), with the leader's checks; what fails is
        ``dropped``."""
        return {m.module: np.asarray(m.q, dtype=float) for m in self.latest(step)}

    def late(self, step: int, everyone: bool) -> list[str]:
        """The modules whose state of ``step`` is due but not here yet: their latest checked
        state is of ``step`` − 1, so they were stepping then (in lockstep the clock moves on
        only once every live module's state of ``step`` is out: it is on its way). Only the
        leader unless ``everyone``. Decodes what came since the last call, as :meth:`latest`."""
        modules = self.taken if everyone else [m for m in (self.leader,) if m in self.taken]
        out = []
        for module in modules:
            self._settle(module)
            taken = self.taken[module]
            if taken and taken[-1].step == step - 1:
                out.append(module)
        return out

    def latest(self, step: int) -> list[ModuleState]:
        """Every other module's latest checked state at or before ``step``, in the config's
        order (what :meth:`others_at_or_before` reads the poses from)."""
        out = []
        for module, taken in self.taken.items():
            self._settle(module)
            best = _latest(taken, step)
            if best is not None:
                out.append(best)
        return out
