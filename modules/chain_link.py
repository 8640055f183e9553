"""Driving docked in a chain: a follower hears how its leader moves, step by step.

While an assembled chain drives as one robot (:mod:`artpark_core.chain_model`), each module
publishes, every step before it moves, how its rear axle moves during the step
(:class:`~artpark_protocol.messages.Motion` on ``module/<id>/motion``). Its follower needs that
of the *same* step to move with it — so it waits for it: the head moves first, then its
follower, and so on down the chain, one message per link and step (vehicle to vehicle).

A leader's motion moves its follower's truth, so it is checked as the leader's states are
(:func:`~artpark_protocol.checks.check_motion`): its q within reach of the leader's last state
the Ticks brought (:class:`~modules.leader_state.StateCache`). One that is not — a faulty
leader's, or a forgery with the leader's credentials — is dropped and the follower keeps
waiting for one that is. Its rear axle's numbers are a command, which the follower's plant
clips to the follower's limits.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

from artpark_protocol.checks import Bounds, check_motion, checked
from artpark_protocol.keys import KeySpace
from artpark_protocol.messages import Motion
from artpark_protocol.runtime import Backoff, Doorbell, StopFlag
from modules.leader_state import StateCache

FIFO = 256
"""Motion messages held per module until taken (beyond it its oldest are let go)."""


class ChainFollower:
    """The leader's motion messages (``follow``), by step. It listens to every module's motion
    from the start — a subscription declared only once the drive begins would miss the first
    messages while the hub learns of it, and a leader's first motion may come before its
    follower knows it follows — and keeps its leader's: only those ring the loop's bell and are
    decoded and checked, against the leader's last state in ``cache`` too; the others are let
    go by their key. Each module's messages are queued apart, in zenoh's thread, each queue
    dropping its oldest when full: a module's flood pushes out its own messages only, and
    nothing fills a channel that zenoh's thread would then wait on (a full FIFO channel blocks
    the thread that delivers everything else — the Ticks too: with every motion in one, a
    module flooding its own motion key while the clock held froze every module)."""

    def __init__(self, session: Any, keys: KeySpace, bounds: Bounds, bell: Doorbell,
                 cache: StateCache) -> None:
        self.bounds = bounds
        self.cache = cache
        self.bell = bell
        self.keys = keys
        self.leader: str | None = None
        self._key: str | None = None
        """the leader's motion key (None: no leader)"""
        self._queues: dict[str, deque[Any]] = {
            keys.motion(m): deque(maxlen=FIFO) for m in sorted(bounds.modules)}
        """per motion key of the run's modules, its samples (others' keys are let go)"""
        self._sub = session.declare_subscriber(keys.motions, self._take)
        self._got: dict[int, Motion] = {}

    def _take(self, sample: Any) -> None:
        """(zenoh's callback thread) Queue a motion by its sender; wake the loop for the
        leader's."""
        key = str(sample.key_expr)
        queue = self._queues.get(key)
        if queue is not None:
            queue.append(sample)  # (its payload copied only when taken)
            if key == self._key:  # (never, without a leader: the key is None)
                self.bell.ring()

    def follow(self, leader: str | None) -> None:
        """Keep ``leader``'s messages from now on (None: no one's)."""
        if leader != self.leader:
            self.leader, self._got = leader, {}
            self._key = None if leader is None else self.keys.motion(leader)

    def wait(self, step: int, timeout: float, stop: StopFlag,
             dropped: Callable[[str, ValueError], None]) -> Motion | None:
        """The leader's motion of ``step``, waited for up to ``timeout`` wall seconds (None:
        none came, or stopped)."""
        deadline = time.monotonic() + timeout
        backoff = Backoff(bell=self.bell)
        while not stop:
            self.drain(dropped)
            m = self._got.pop(step, None)
            if m is not None:
                self._got = {k: v for k, v in self._got.items() if k > step}
                return m
            if time.monotonic() > deadline:
                return None
            backoff.wait()
        return None

    def drain(self, dropped: Callable[[str, ValueError], None]) -> None:
        """Take the queued messages (the leader's kept, the others' let go)."""
        for other, waiting in self._queues.items():
            if other != self._key:
                waiting.clear()  # another module's (or no leader: the key is None)
        key = self._key
        queue = self._queues.get(key) if key is not None else None
        while queue:
            sample = queue.popleft()
            try:
                msg = checked(key, sample.payload.to_bytes(), self.bounds)
                if not isinstance(msg, Motion) or msg.module != self.leader:
                    continue
                prev = self.cache.newest.get(msg.module)
                if prev is not None and msg.step <= prev.step:
                    continue  # of a step gone by: no longer waited for
                check_motion(prev, msg, self.bounds)
            except ValueError as exc:
                dropped(key, exc)
                continue
            self._got[msg.step] = msg
