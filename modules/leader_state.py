"""The latest states of the other modules, as a module process hears of them.

They come with the clock: Tick k carries the latest state of every module that the coordinator
counted before step k (:class:`~artpark_protocol.messages.Tick`) — in lockstep exactly every
live module's state of step k − 1. The Tick has been checked as a whole before it is stepped
(:func:`artpark_protocol.checks.checked`: each state it carries makes sense, is of an earlier
step, one per module), and the coordinator counted each state only once it passed its own gate
(its motion is plausible), so a forged state on a module's key never reaches another module's
sensors. A module therefore senses the same neighbours in every run of the same config
whatever order the bus delivered the states in. Its own state, which the Tick carries too, is
not kept.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from artpark_protocol.messages import ModuleState


class StateCache:
    """The latest state of every module of ``modules`` but ``me``, as the Ticks brought them,
    and which of them is the leader."""

    def __init__(self, modules: list[str], *, me: str | None = None) -> None:
        self.me = me
        self.order = [m for m in modules if m != me]
        self.leader: str | None = None
        self.newest: dict[str, ModuleState] = {}
        """the latest state taken of each module"""

    def take(self, states: Iterable[ModuleState]) -> None:
        """The states a checked Tick carries: each replaces an older one of its module."""
        for st in states:
            m = st.module
            if m == self.me or m not in self.order:
                continue
            old = self.newest.get(m)
            if old is None or st.step > old.step:
                self.newest[m] = st

    def follow(self, leader: str | None) -> None:
        """Switch to a new leader (None: none)."""
        self.leader = leader

    def at_or_before(self, step: int) -> np.ndarray | None:
        """The leader's truth q (4,) [x, y, ψ, φ] at its latest step <= ``step`` (None: none
        known, or no leader)."""
        st = self.newest.get(self.leader) if self.leader is not None else None
        return None if st is None or st.step > step else np.asarray(st.q, dtype=float)

    def others_at_or_before(self, step: int) -> dict[str, np.ndarray]:
        """Every other module's truth q (4,) (world) at its latest step <= ``step``, by module
        id in the config's order; the leader included, ``me`` not, a module of which nothing is
        known yet left out."""
        return {m.module: np.asarray(m.q, dtype=float) for m in self.latest(step)}

    def latest(self, step: int) -> list[ModuleState]:
        """Every other module's latest state at or before ``step``, in the config's order."""
        out = []
        for m in self.order:
            st = self.newest.get(m)
            if st is not None and st.step <= step:
                out.append(st)
        return out


def train_behind(me: str, states: Mapping[str, ModuleState]) -> set[str]:
    """The modules latched behind ``me``, all the way down, as their last ``states`` say."""
    behind: dict[str, list[str]] = {}
    for m, st in states.items():
        if st.docked_to is not None and m != me:
            behind.setdefault(st.docked_to, []).append(m)
    train: set[str] = set()
    todo = list(behind.get(me, ()))
    while todo:
        m = todo.pop()
        if m not in train and m != me:
            train.add(m)
            todo.extend(behind.get(m, ()))
    return train
