"""A module process: its world side and robot side on the swarm bus.

Subscribes (FIFO channels, polled in the main loop, never in a callback): ``clock`` and
``coordinator/**`` (its assignment, coordinator events). It hears of the other modules from the
clock alone: Tick k carries the latest state of every module the coordinator counted (in
lockstep every live module's state of step k − 1; :class:`~modules.leader_state.StateCache`).
Every message is checked for sense (:mod:`artpark_protocol.checks`) before it is used: only the
next Tick is stepped, nothing more than one step ahead of its own clock is taken, an assignment
it cannot follow is refused (:meth:`~modules.robot.RobotSide.assign`); what fails is counted,
logged once per kind and dropped. On each Tick k it first drains the coordinator's channel —
whatever the coordinator sent before the Tick is already queued there — then steps with its
leader's and the other modules' states from the Tick:

1. the world side senses (:meth:`~modules.world.WorldSide.sense`),
2. localisation and, with ``avoidance.enabled``, neighbour sensing join the readings
   (:meth:`~modules.world.WorldSide.surroundings`, from the others' states in the Tick);
   the robot side decides on those readings alone (:meth:`~modules.robot.RobotSide.step`),
3. the process publishes its state, telemetry and events,
4. the world side integrates the command (and notes whether it asks to engage the latch).

Resuming. On start it asks the coordinator (``coordinator/resume/<id>``, a query) for its own
last state: when the run is under way — this process replaces a lost one — its body takes up
that state (its last published one), its latch and its assignment, and the first Tick it takes
may be any later step. A link of a moving chain (:attr:`~modules.robot.RobotSide.rides`) first
takes again the steps from its last state's to the coordinator's (:func:`catch_up`): a follower
on its leader's last motions (``module/<leader>/history``, which every module serves of its
own; a leader lost with it is waited for until it is back), the head on its path. While a
module ahead of it is away, a follower waits for its leader's motion
(:mod:`modules.chain_link`). It serves its own status (``module/<id>/status``: its last state,
its assignment, the last chain message it heard — the run's ledger — and since when it is
docked) to a restarted coordinator. When the coordinator leaves it holds (no Tick, no motion)
and waits up to ``supervision.hub_timeout`` for it to come back — zenoh reconnects by itself —
then takes the next Tick again (a repeat of its last step, whose state the new coordinator has
from its status, is passed over).

Exits on the coordinator's ``done`` event, when the coordinator stays away beyond
``supervision.hub_timeout``, or on SIGTERM/SIGINT — always closing its zenoh session.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import replace

import numpy as np

from artpark_protocol.checks import Bounds, check_not_ahead, check_tick, checked
from artpark_protocol.config import SwarmConfig
from artpark_protocol.errors import UserError
from artpark_protocol.ids import COORDINATOR
from artpark_protocol.keys import KeySpace
from artpark_protocol.messages import (
    Assignment,
    Chain,
    Event,
    ModuleState,
    Motion,
    Resume,
    Status,
    Telemetry,
    Tick,
    chain_ahead,
    encode,
    kind_of,
)
from artpark_protocol.runtime import Backoff, Doorbell, DropCounter, StopFlag
from artpark_protocol.transport import join_swarm
from modules.chain_link import LATE_HOLD, ChainFollower, MotionHistory, Presence, leader_lead
from modules.leader_state import StateCache, train_behind
from modules.robot import RobotSide
from modules.sensors import Readings
from modules.world import WorldSide

FIFO_CAPACITY = 4096
RESUME_TIMEOUT = 2.0
"""Wall seconds a starting module waits for the coordinator's answer to its resume query (it
asks again, up to ``supervision.hub_timeout``: the coordinator may be restarting)."""


def main(config: SwarmConfig, module_id: str, *, connect: list[str] | None = None,
         log: logging.Logger | None = None) -> int:
    """Run module ``module_id`` until the swarm is done; the exit code."""
    import zenoh

    log = log or logging.getLogger(module_id)
    if module_id not in config.module_ids:
        raise UserError(f"--id: unknown module {module_id!r}; the config has "
                        f"{', '.join(config.module_ids)}")
    stop = StopFlag.install()
    world = WorldSide(config, module_id)
    robot = RobotSide(config, module_id)
    starts_docked = dict(config.start_links()).get(module_id)
    if starts_docked is not None:  # start.chain: the run starts with the latch closed
        robot.resume(None, starts_docked, config.start.chain if config.start else [])
    swarm = config.swarm
    keys = KeySpace(swarm)
    drops = DropCounter(log)
    bounds = Bounds.of(config)
    block = zenoh.CongestionControl.BLOCK
    code = 0
    last_step = -1
    coordinator_seen = False
    session = join_swarm(config.zenoh, log, connect)
    if session is None:
        return 1
    with session as s:
        fifo = zenoh.handlers.FifoChannel
        clock = s.declare_subscriber(keys.clock, fifo(FIFO_CAPACITY))
        coord = s.declare_subscriber(keys.coordinator_all, fifo(FIFO_CAPACITY))
        bell = Doorbell()  # the loop sleeps until a tick or the coordinator's word comes
        s.declare_subscriber(keys.clock, bell.ring)
        s.declare_subscriber(keys.coordinator_all, bell.ring)
        alive = s.liveliness().declare_subscriber(keys.alive(COORDINATOR), fifo(64),
                                                  history=True)
        pub_state = s.declare_publisher(keys.state(module_id), congestion_control=block)
        pub_tel = s.declare_publisher(keys.telemetry(module_id), congestion_control=block)
        pub_event = s.declare_publisher(keys.module_event(module_id), congestion_control=block)
        pub_motion = s.declare_publisher(keys.motion(module_id), congestion_control=block)

        def event(kind: str, text: str, data: dict | None = None) -> None:
            step = max(last_step, 0)
            pub_event.put(encode(Event(swarm=swarm, module=module_id, step=step,
                                       sim_time=step * config.sim.control_period, kind=kind,
                                       text=text, data=data or {})))

        moved = False
        """its last step sent a motion (so the next one without says so)"""

        def motion_of(k: int, q: list[float], rear: list[float] | None) -> bytes:
            return encode(Motion(swarm=swarm, module=module_id, step=k,
                                 sim_time=k * config.sim.control_period, q=q, rear=rear))

        def put_motion(k: int, q: list[float], rear: list[float] | None) -> None:
            """Step ``k``'s motion from ``q``, sent; ``rear`` None (none for its follower):
            sent the step it stops moving, served from its history after."""
            nonlocal moved
            if rear is not None or moved:
                payload = motion_of(k, q, rear)
                pub_motion.put(payload)
                history.keep(payload)
            else:
                history.still(lambda: motion_of(k, q, None))
            moved = rear is not None

        def dropped(key: str, exc: ValueError) -> None:
            """Count a rejected message; the first of each kind is logged and announced."""
            if drops.reject(key, exc):
                kind = kind_of(exc)
                event("dropped", f"dropped {drops.count} bad message(s); first {kind}",
                      {"count": drops.count, "key": key, "kind": kind, "reason": str(exc)})

        jump = False
        """the next Tick may be any step from ``last_step`` on (resumed, or the hub came back)"""
        cache = StateCache(config.module_ids, me=module_id)
        follows = ChainFollower(s, keys, bounds, bell, cache)
        """driving docked in a chain: the leader's motion messages"""
        history = MotionHistory(s, keys, module_id)
        """its own last motions, for a restarted follower"""
        sup = config.supervision
        presence = Presence(s, keys, sup.rejoin_timeout if sup.restart == "on-failure" else 0.0)
        """who is there: a follower waits for a module ahead that may come back"""
        my_assign = keys.assign(module_id)

        def drain_coordinator() -> bool:
            """Apply queued assignments; True when the coordinator said ``done``."""
            nonlocal last_chain
            done = False
            while (sample := coord.try_recv()) is not None:
                key = str(sample.key_expr)
                if key not in (my_assign, keys.coordinator_event, keys.chain):
                    continue  # other modules' assignments
                try:
                    msg = checked(key, sample.payload.to_bytes(), bounds)
                    if not jump:  # (resumed: the run is ahead until the next Tick)
                        check_not_ahead(msg, last_step)
                    events = robot.assign(msg) if isinstance(msg, Assignment) else []
                except ValueError as exc:
                    dropped(key, exc)
                    continue
                if isinstance(msg, Assignment):
                    for ev in events:
                        pub_event.put(encode(ev))
                    cache.follow(robot.leader)
                elif isinstance(msg, Chain):
                    robot.set_order(msg.order)
                    last_chain = msg
                elif isinstance(msg, Event) and msg.kind == "done":
                    done = True
            return done

        status_q = s.declare_queryable(keys.status(module_id), fifo(16))
        last_state: ModuleState | None = None
        last_chain: Chain | None = None
        docked_since: int | None = None

        def serve_status() -> None:
            history.serve()
            while (query := status_q.try_recv()) is not None:
                with query:
                    step = max(last_step, 0)
                    query.reply(keys.status(module_id), encode(Status(
                        swarm=swarm, module=module_id, step=step,
                        sim_time=step * config.sim.control_period, state=last_state,
                        assignment=robot.assignment, chain=last_chain,
                        docked_since=docked_since, others=cache.latest(step),
                        hub_lost_for=hub_gap if hub_lost is None
                        else time.monotonic() - hub_lost)))

        resumed = None
        deadline = time.monotonic() + config.supervision.hub_timeout
        while resumed is None and not stop:  # no answer: the coordinator is being restarted
            resumed = ask_resume(s, keys.resume(module_id), module_id, bounds, dropped)
            if resumed is None and time.monotonic() > deadline:
                log.error("the coordinator did not answer within %g s",
                          config.supervision.hub_timeout)
                return 1
        if resumed is not None and resumed.state is not None:
            st = resumed.state
            world.resume(np.asarray(st.q, dtype=float))
            for ev in robot.resume(resumed.assignment, st.docked_to, resumed.order, st.step):
                pub_event.put(encode(ev))
            cache.follow(robot.leader)
            last_step, last_state, jump = st.step, st, True
            docked_since = st.step if st.docked_to is not None else None
            if robot.rides:  # a link of a moving chain: it takes again the steps it missed
                lead = None
                upto = resumed.step  # (the coordinator's: made, or being made)
                if robot.docked_to is not None:  # its leader's motions lead it
                    t0 = time.monotonic()
                    lead, there = leader_lead(s, keys, follows, presence, robot.docked_to,
                                              st.step, upto, bounds, dropped,
                                              config.sim.step_timeout / 4, stop)
                    if not there:
                        log.warning("%s is not there: taking its steps again without it",
                                    robot.docked_to)
                    elif time.monotonic() - t0 > 0.5:
                        log.info("waited %.1f s for %s's motions", time.monotonic() - t0,
                                 robot.docked_to)
                    upto = min(upto, max(lead, default=st.step - 1))
                for k, q, motion in catch_up(world, robot, lead, st.step, upto):
                    t = k * config.sim.control_period
                    put_motion(k, q, motion)
                    if k > st.step:  # (the state of its last step the coordinator has)
                        last_state = ModuleState(
                            swarm=swarm, module=module_id, step=k, sim_time=t, q=q,
                            phase=robot.phase, leader=robot.leader, docked_to=robot.docked_to)
                        pub_state.put(encode(last_state))
                    last_step = k
                if upto >= st.step:
                    log.info("took again steps %d to %d%s", st.step, upto,
                             f" on {robot.docked_to}'s motions" if robot.docked_to else "")
            log.info("resumed at step %d: %s%s", st.step, st.phase,
                     f" to {st.docked_to}" if st.docked_to else "")
        token = s.liveliness().declare_token(keys.alive(module_id))
        log.info("joined swarm %s as %s (%s)", swarm, module_id, config.controller.name)
        if resumed is not None and resumed.state is not None:
            event("resumed", f"{module_id} resumed at step {last_step} ({robot.phase})",
                  {"step": last_step, "phase": robot.phase})
        else:
            event("started", f"{module_id} started", {"controller": config.controller.name})
        backoff = Backoff(bell=bell)
        hub_lost: float | None = None
        hub_gap: float | None = None
        """[wall s] how long the last loss of the coordinator lasted"""
        while not stop:
            while (a := alive.try_recv()) is not None:
                if a.kind == zenoh.SampleKind.PUT:
                    if hub_lost is not None:
                        hub_gap = time.monotonic() - hub_lost
                        log.info("the coordinator is back after %.1f s", hub_gap)
                        hub_lost, jump = None, True
                    coordinator_seen = True
                elif coordinator_seen and hub_lost is None:
                    log.warning("the coordinator left; holding for up to %g s",
                                config.supervision.hub_timeout)
                    hub_lost = time.monotonic()
            if hub_lost is not None and (time.monotonic() - hub_lost
                                         > config.supervision.hub_timeout):
                log.error("the coordinator stayed away for %g s; stopping",
                          config.supervision.hub_timeout)
                code = 1
                break
            serve_status()
            sample = clock.try_recv()
            if sample is None:
                if drain_coordinator():
                    log.info("coordinator says done")
                    break
                backoff.wait()
                continue
            backoff.reset()
            done = drain_coordinator()
            if done:
                break
            try:
                tick = checked(str(sample.key_expr), sample.payload.to_bytes(), bounds)
                assert isinstance(tick, Tick)
                if jump and tick.step == last_step:
                    continue  # a resumed hub ticks the last step again: its state is known
                if not jump:
                    check_tick(tick.step, last_step)  # only the next step: lockstep
                elif tick.step <= last_step:
                    check_tick(tick.step, last_step)  # stale
            except ValueError as exc:
                dropped(str(sample.key_expr), exc)
                continue
            jump = False
            last_step = tick.step
            cache.take(tick.states)
            k, t = tick.step, tick.sim_time
            q = world.q.copy()
            sees_others = config.avoidance.enabled or world.sees_others(robot.tracking)
            others = cache.others_at_or_before(k - 1) if sees_others else None
            readings, truth, world_events = world.sense(
                k, t, robot.tracking, cache.at_or_before(k - 1), others=others)
            if config.avoidance.enabled:
                assert others is not None
                position, near = world.surroundings(others)
                readings = replace(readings, position=position, neighbours=near)
            else:  # localisation still (staging drives on it), no neighbours sensed
                readings = replace(readings, position=world.surroundings({})[0])
            task = robot.assignment.task if robot.assignment is not None else None
            driving, towed = task == "drive", task == "follow"
            robot.train = train_behind(module_id, cache.newest)
            follows.follow(robot.docked_to if driving or towed else None)
            follows.drain(dropped)  # (others' chains drive too: let theirs go every step)
            if (driving or towed) and robot.docked_to is not None:
                lead_state = cache.newest.get(robot.docked_to)
                first = robot.drive_steps == 0 if driving else robot.follow_steps == 0
                moves = ("driving",) if driving else ("docking", "driving")
                if first or (lead_state is not None and lead_state.phase in moves):
                    ahead = chain_ahead(robot.docked_to, cache.newest)
                    late = time.monotonic() + LATE_HOLD * config.sim.step_timeout

                    def held(ahead: list[str] = ahead, late: float = late) -> bool:
                        return presence.away_ahead(ahead) or presence.there_until(ahead[0], late)

                    motion = follows.wait(k, config.sim.step_timeout / 4, stop, dropped,
                                          held=held, idle=serve_status)
                    if motion is None:
                        log.warning("[%d] no motion from %s within %g s: standing", k,
                                    robot.docked_to, config.sim.step_timeout / 4)
                    elif motion.rear is not None:
                        beta = world.coupler_angle(np.asarray(motion.q, dtype=float))
                        truth.coupler_angle = beta
                        readings = replace(readings, coupler_angle=beta,
                                           leader_rear=(motion.rear[0], motion.rear[1]))
            u, view = robot.step(readings)
            put_motion(k, [float(x) for x in q],
                       [float(x) for x in robot.rear]
                       if (driving or robot.towing) and robot.rear is not None else None)
            for note in robot.take_notes():
                log.info("[%d] %s", k, note)
            if robot.phase == "docked" and docked_since is None:
                docked_since = k
            for ev in world_events:
                pub_event.put(encode(ev))
            pub_tel.put(encode(Telemetry(swarm=swarm, module=module_id, step=k, sim_time=t,
                                         truth=truth, robot=view)))
            last_state = ModuleState(swarm=swarm, module=module_id, step=k, sim_time=t,
                                     q=[float(x) for x in q], phase=robot.phase,
                                     leader=robot.leader, docked_to=robot.docked_to)
            pub_state.put(encode(last_state))
            world.integrate(u, engage=robot.engage)
        why = "signal" if stop.signum and stop.signum > 0 else "done"
        event("stopped", f"{module_id} stopped ({why})",
              {"dropped": drops.count, "steps": last_step + 1})
        token.undeclare()
        log.info("stopped (%s) after %d steps, %s", why, last_step + 1, drops.summary())
    return code


def catch_up(world: WorldSide, robot: RobotSide, lead: dict[int, Motion] | None, first: int,
             last: int) -> Iterator[tuple[int, list[float], list[float] | None]]:
    """A restarted link of a moving chain (:attr:`~modules.robot.RobotSide.rides`) takes
    again steps ``first`` (its last state's, made but perhaps not integrated) to ``last`` (the
    coordinator's step): each as its lost process made it or would have, the plant integrated.
    A follower on its leader's motions ``lead`` by step — the command from the leader's rear
    axle and the pin's angle; standing where one is missing, as it would have after waiting for
    it —, the head (``lead`` None) on its path (its localisation drawn anew). Yields (step, q
    before the step, its own rear axle's motion or None) before each integration: the caller
    publishes what the lost process may not have."""
    for k in range(first, last + 1):
        motion = None if lead is None else lead.get(k)
        if motion is not None and motion.rear is None:
            motion = None  # (its leader made this step without one)
        q = world.q.copy()
        readings = Readings(phi=float(q[3]))
        if lead is None:
            readings = replace(readings, position=world.surroundings({})[0])
        elif motion is not None:
            readings = replace(readings, leader_rear=(motion.rear[0], motion.rear[1]),
                               coupler_angle=world.coupler_angle(np.asarray(motion.q)))
        u, _ = robot.step(readings)
        rear = None if robot.rear is None else [float(x) for x in robot.rear]
        yield k, [float(x) for x in q], rear
        world.integrate(u, engage=robot.engage)


def ask_resume(session: object, key: str, module_id: str, bounds: Bounds,
               dropped: Callable[[str, ValueError], None]) -> Resume | None:
    """The coordinator's answer to this module's resume query (None: no answer within
    :data:`RESUME_TIMEOUT`, or none that makes sense — then it starts afresh)."""
    replies = session.get(key, timeout=RESUME_TIMEOUT)  # type: ignore[attr-defined]
    for reply in replies:
        if reply.ok is None:
            continue
        try:
            msg = checked(str(reply.ok.key_expr), reply.ok.payload.to_bytes(), bounds)
        except ValueError as exc:
            dropped(key, exc)
            continue
        if isinstance(msg, Resume) and msg.to == module_id:
            return msg
    return None
