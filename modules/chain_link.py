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

A module lost in a riding chain comes back where it was. Each module keeps its last few motions
(:class:`MotionHistory`) and serves them on ``module/<id>/history``; a restarted follower asks
its leader for them (:func:`leader_motions`) and takes again the steps its lost process had
made or was making (``modules.process``) — once its leader is there: a leader lost with it is
waited for (:meth:`Presence.wait_present`), for it serves the motions of its own steps taken
again only when it is back (it declares its token then). Meanwhile the modules behind it wait
for its motion — not the usual quarter of ``sim.step_timeout``, but as long as a module ahead
of them in the chain is away and may still come back (:class:`Presence`, from the members'
liveliness tokens), and the coordinator holds the clock for it: so no link opens.

A leader that is there but late — a hung process, whose token stays — is waited for too, up to
:data:`LATE_HOLD` × ``sim.step_timeout``: the coordinator declares it stalled after
``step_timeout`` (and stalls no module waiting behind it), its supervisor kills it, and from
then on it is away and its restart is waited for as above. A leader that makes a step without
a motion says so (a :class:`~artpark_protocol.messages.Motion` without ``rear``: published the
step it stops towing, served from its history after), so a follower stands then at once.
"""

from __future__ import annotations

import math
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
HISTORY = 16
"""A module's own last motions kept for a restarted follower (which needs one or two)."""
HISTORY_TIMEOUT = 2.0
"""[wall s] how long a restarted follower waits for its leader's history."""
ASK_TIMEOUT = 0.2
"""[wall s] how long a follower waiting for a late motion waits for its leader's history."""
LATE_HOLD = 1.5
"""A follower waits for the motion of a leader that is there at most this × ``step_timeout``
(the coordinator stalls a hung one after ``step_timeout``, and it is killed)."""


class MotionHistory:
    """A module's own last :data:`HISTORY` motion payloads, served on ``module/<id>/history``
    to whoever asks (the access-control list lets only modules ask; a restarted follower and a
    follower whose leader's motion is late do): one reply per motion, and one for the last step
    it made without a motion (:meth:`still`: a Motion whose ``rear`` is None). The queries wait
    in a ring (a flood of them pushes out the oldest, never blocks zenoh's thread) until
    :meth:`serve`, called in the main loop."""

    def __init__(self, session: Any, keys: KeySpace, module_id: str) -> None:
        import zenoh

        self.key = keys.history(module_id)
        self._kept: deque[bytes] = deque(maxlen=HISTORY)
        self._still: Callable[[], bytes] | None = None
        self._queries = session.declare_queryable(self.key, zenoh.handlers.RingChannel(16))

    def keep(self, payload: bytes) -> None:
        """One more motion as published (its encoded payload)."""
        self._kept.append(payload)

    def still(self, payload: Callable[[], bytes]) -> None:
        """The module made its latest step without a motion; ``payload()`` encodes the Motion
        that says so (called only when someone asks: most steps of most modules are such)."""
        self._still = payload

    def serve(self) -> None:
        """Answer the queries waiting."""
        while (query := self._queries.try_recv()) is not None:
            with query:
                for payload in self._kept:
                    query.reply(self.key, payload)
                if self._still is not None:
                    query.reply(self.key, self._still())


def leader_motions(session: Any, keys: KeySpace, leader: str, bounds: Bounds,
                   dropped: Callable[[str, ValueError], None],
                   timeout: float = HISTORY_TIMEOUT) -> dict[int, Motion]:
    """``leader``'s last motions by step, as it serves them (none: it did not answer in
    ``timeout`` s); each checked as a motion on its own key is, its q against the leader's start
    (a restarted module has no state of it yet)."""
    import zenoh

    key = keys.history(leader)
    out: dict[int, Motion] = {}
    # every reply (they share the key: zenoh's default consolidation would keep the last one)
    for reply in session.get(key, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is None:
            continue
        try:
            msg = checked(str(reply.ok.key_expr), reply.ok.payload.to_bytes(), bounds)
            if not isinstance(msg, Motion):
                continue
            check_motion(None, msg, bounds)
        except ValueError as exc:
            dropped(key, exc)
            continue
        out[msg.step] = msg
    return out


class Presence:
    """Who of the swarm is there, from the liveliness tokens (a callback that only notes the
    time a member left or clears it: no zenoh call, nothing that blocks): :meth:`away_ahead`
    tells a follower whether to keep waiting for its leader's motion."""

    def __init__(self, session: Any, keys: KeySpace, rejoin_timeout: float) -> None:
        import zenoh

        self._keys = keys
        self._put = zenoh.SampleKind.PUT
        self.rejoin_timeout = rejoin_timeout
        """[wall s] how long a lost module may take to come back (0: restarts off)"""
        self.left_at: dict[str, float] = {}
        """members gone: the wall time they left"""
        self.present: set[str] = set()
        """members whose token is there"""
        self._sub = session.liveliness().declare_subscriber(keys.alive_all, self._take,
                                                            history=True)

    def _take(self, sample: Any) -> None:
        try:
            member = self._keys.parse(str(sample.key_expr)).member
        except ValueError:
            return
        if member is None:
            return
        if sample.kind == self._put:
            self.left_at.pop(member, None)
            self.present.add(member)
        else:
            self.left_at[member] = time.monotonic()
            self.present.discard(member)

    def away_ahead(self, ahead: list[str]) -> bool:
        """Whether one of ``ahead`` (the modules ahead in the chain) is gone but may still
        come back: it left less than ``rejoin_timeout`` ago."""
        now, left = time.monotonic(), self.left_at
        return any(now - left.get(m, -math.inf) < self.rejoin_timeout for m in ahead)

    def there_until(self, member: str, until: float) -> bool:
        """Whether ``member``'s token is there and the wall clock (monotonic) is before
        ``until``: how long a follower waits for a leader that is there but late."""
        return member in self.present and time.monotonic() < until

    def wait_present(self, member: str, timeout: float, stop: StopFlag) -> bool:
        """Wait up to ``timeout`` wall seconds for ``member``'s token (a restarted follower
        whose leader is itself being restarted: its history comes once the leader has taken
        its own steps again, and the leader declares its token only then); whether it is
        there. A new subscriber hears the tokens already there soon after it is declared, so
        a present member is seen within a few polls."""
        deadline = time.monotonic() + timeout
        while member not in self.present:
            if stop or time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True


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
        self._session = session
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
             dropped: Callable[[str, ValueError], None],
             held: Callable[[], bool] = lambda: False,
             idle: Callable[[], None] = lambda: None) -> Motion | None:
        """The leader's motion of ``step``, waited for up to ``timeout`` wall seconds — and
        beyond while ``held()`` (a module ahead is away and may come back, or the leader is
        there but late) — calling ``idle()`` between polls (None: none came, or stopped; its
        ``rear`` None: the leader made the step without one).

        One that is late is asked of the leader's history too, every quarter of ``timeout``:
        a motion published as the hub went down is lost with it, and the leader, which has
        made that step, will not send it again (killed with the hub mid-step, the clock comes
        back at the step the follower had not begun)."""
        start = time.monotonic()
        deadline, ask = start + timeout, start + timeout / 4
        backoff = Backoff(bell=self.bell)
        while not stop:
            self.drain(dropped)
            m = self._got.pop(step, None)
            if m is not None:
                self._got = {k: v for k, v in self._got.items() if k > step}
                return m
            now = time.monotonic()
            if held():  # (and once it is back, the usual time for its motion)
                deadline = now + timeout
            elif now > deadline:
                return None
            if now >= ask:
                self._ask_history(dropped)
                ask = time.monotonic() + timeout / 4
                continue
            idle()
            backoff.wait()
        return None

    def _ask_history(self, dropped: Callable[[str, ValueError], None]) -> None:
        """Take the leader's last motions (:func:`leader_motions`) that are newer than its last
        state in the cache, checked against it as :meth:`drain` checks those that come."""
        leader = self.leader
        if leader is None:
            return
        prev = self.cache.newest.get(leader)
        for k, msg in leader_motions(self._session, self.keys, leader, self.bounds, dropped,
                                     timeout=ASK_TIMEOUT).items():
            if k in self._got or (prev is not None and k <= prev.step):
                continue
            try:
                check_motion(prev, msg, self.bounds)
            except ValueError as exc:
                dropped(self.keys.history(leader), exc)
                continue
            self._got[k] = msg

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


def leader_lead(session: Any, keys: KeySpace, follows: ChainFollower, presence: Presence,
                leader: str, first: int, last: int, bounds: Bounds,
                dropped: Callable[[str, ValueError], None], timeout: float, stop: StopFlag
                ) -> tuple[dict[int, Motion], bool]:
    """The motions of ``leader`` by step that a restarted follower takes its steps ``first``
    (its last state's) to ``last`` (the coordinator's) again on, and whether the leader is
    there.

    A leader lost with it is waited for first (:meth:`Presence.wait_present`, up to
    ``rejoin_timeout``): it declares its token once it has taken its own steps again, and
    serves their motions then. Its history (:func:`leader_motions`) may still end before
    ``last`` although it was moving at the follower's last step: a module ahead of it is away
    and the clock holds. Its next motions are then waited for as they come (``follows``, each
    up to ``timeout`` and beyond while the leader is there, for half ``rejoin_timeout`` in all):
    the steps the follower takes again end where the leader's motions do."""
    there = presence.wait_present(leader, presence.rejoin_timeout, stop)
    lead = leader_motions(session, keys, leader, bounds, dropped)
    made = max(lead, default=-1)
    if there and first - 1 <= made < last:
        follows.follow(leader)
        give_up = time.monotonic() + presence.rejoin_timeout / 2
        for k in range(made + 1, last + 1):
            motion = follows.wait(k, timeout, stop, dropped,
                                  held=lambda: presence.there_until(leader, give_up))
            if motion is None:
                break
            lead[k] = motion
    return lead, there
