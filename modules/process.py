"""A module process: its world side and robot side on the swarm bus.

Subscribes (FIFO channels, polled in the main loop, never in a callback): ``clock``,
``coordinator/**`` (its assignment, coordinator events) and ``module/*/state`` (its leader's
decoded on arrival, the others' only when the world side needs them — the camera is on and
occlusion simulated — :class:`~modules.leader_state.StateCache`). Every message is checked for
sense (:mod:`artpark_protocol.checks`) before it is used: only the next Tick is stepped, nothing
more than one step ahead of its own clock is taken, an assignment it cannot follow is refused
(:meth:`~modules.robot.RobotSide.assign`); what fails is counted, logged once per kind and
dropped. On each Tick k it first drains the other channels — whatever arrived before the Tick
is already queued there — then steps with its leader's and the other modules' states of step
k − 1 (lockstep: the coordinator sent Tick k only after every state of step k − 1, and the hub
forwards in order):

1. the world side senses (:meth:`~modules.world.WorldSide.sense`),
2. with ``avoidance.enabled``, localisation and neighbour sensing join the readings
   (:meth:`~modules.world.WorldSide.surroundings`, from the others' states of step k − 1);
   the robot side decides on those readings alone (:meth:`~modules.robot.RobotSide.step`),
3. the process publishes its state, telemetry and events,
4. the world side integrates the command (and notes whether it asks to engage the latch).

Exits on the coordinator's ``done`` event, when the coordinator leaves, or on SIGTERM/SIGINT —
always closing its zenoh session.
"""

from __future__ import annotations

import logging
from dataclasses import replace

from artpark_protocol import keys as keyspace
from artpark_protocol.checks import Bounds, check_not_ahead, check_tick, checked
from artpark_protocol.config import SwarmConfig
from artpark_protocol.errors import UserError
from artpark_protocol.ids import COORDINATOR
from artpark_protocol.messages import (
    FOREIGN,
    Assignment,
    Chain,
    Event,
    ModuleState,
    Rejected,
    Telemetry,
    Tick,
    encode,
    kind_of,
)
from artpark_protocol.runtime import Backoff, DropCounter, StopFlag
from artpark_protocol.transport import join_swarm
from modules.leader_state import StateCache
from modules.robot import RobotSide
from modules.world import WorldSide

FIFO_CAPACITY = 4096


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
    swarm = config.swarm
    keys = keyspace.KeySpace(swarm)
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
        states = s.declare_subscriber(keys.states, fifo(FIFO_CAPACITY))
        alive = s.liveliness().declare_subscriber(keys.alive(COORDINATOR), fifo(64),
                                                  history=True)
        pub_state = s.declare_publisher(keys.state(module_id), congestion_control=block)
        pub_tel = s.declare_publisher(keys.telemetry(module_id), congestion_control=block)
        pub_event = s.declare_publisher(keys.module_event(module_id), congestion_control=block)

        def event(kind: str, text: str, data: dict | None = None) -> None:
            step = max(last_step, 0)
            pub_event.put(encode(Event(swarm=swarm, module=module_id, step=step,
                                       sim_time=step * config.sim.control_period, kind=kind,
                                       text=text, data=data or {})))

        def dropped(key: str, exc: ValueError) -> None:
            """Count a rejected message; the first of each kind is logged and announced."""
            if drops.reject(key, exc):
                kind = kind_of(exc)
                event("dropped", f"dropped {drops.count} bad message(s); first {kind}",
                      {"count": drops.count, "key": key, "kind": kind, "reason": str(exc)})

        cache = StateCache(keys, config.module_ids, dropped, bounds, me=module_id)
        my_assign = keys.assign(module_id)

        def drain_coordinator() -> bool:
            """Apply queued assignments; True when the coordinator said ``done``."""
            done = False
            while (sample := coord.try_recv()) is not None:
                key = str(sample.key_expr)
                if key not in (my_assign, keys.coordinator_event, keys.chain):
                    continue  # other modules' assignments
                try:
                    msg = checked(key, sample.payload.to_bytes(), bounds)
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
                elif isinstance(msg, Event) and msg.kind == "done":
                    done = True
            return done

        def drain_states() -> None:
            while (sample := states.try_recv()) is not None:
                key = str(sample.key_expr)
                try:
                    k = keys.parse(key)
                except ValueError as exc:
                    dropped(key, Rejected(FOREIGN, str(exc)))
                    continue
                if k.topic != keyspace.STATE or k.member is None:
                    dropped(key, Rejected(FOREIGN, "not a state key"))
                    continue
                cache.add(k.member, sample.payload.to_bytes())

        token = s.liveliness().declare_token(keys.alive(module_id))
        log.info("joined swarm %s as %s (%s)", swarm, module_id, config.controller.name)
        event("started", f"{module_id} started", {"controller": config.controller.name})
        backoff = Backoff()
        while not stop:
            while (a := alive.try_recv()) is not None:
                if a.kind == zenoh.SampleKind.PUT:
                    coordinator_seen = True
                elif coordinator_seen:
                    log.error("the coordinator left; stopping")
                    code = 1
                    stop.set(-1)
            sample = clock.try_recv()
            if sample is None:
                if drain_coordinator():
                    log.info("coordinator says done")
                    break
                drain_states()
                backoff.wait()
                continue
            backoff.reset()
            done = drain_coordinator()
            drain_states()
            if done:
                break
            try:
                tick = checked(str(sample.key_expr), sample.payload.to_bytes(), bounds)
                check_tick(tick.step, last_step)  # only the next step: lockstep
            except ValueError as exc:
                dropped(str(sample.key_expr), exc)
                continue
            assert isinstance(tick, Tick)
            last_step = cache.now = tick.step
            k, t = tick.step, tick.sim_time
            q = world.q.copy()
            others = (cache.others_at_or_before(k - 1)
                      if config.avoidance.enabled or world.sees_others(robot.tracking) else None)
            readings, truth, world_events = world.sense(
                k, t, robot.tracking, cache.at_or_before(k - 1), others=others)
            if config.avoidance.enabled:
                assert others is not None
                position, near = world.surroundings(others)
                readings = replace(readings, position=position, neighbours=near)
            u, view = robot.step(readings)
            for ev in world_events:
                pub_event.put(encode(ev))
            pub_tel.put(encode(Telemetry(swarm=swarm, module=module_id, step=k, sim_time=t,
                                         truth=truth, robot=view)))
            pub_state.put(encode(ModuleState(swarm=swarm, module=module_id, step=k, sim_time=t,
                                             q=[float(x) for x in q], phase=robot.phase,
                                             leader=robot.leader,
                                             docked_to=robot.docked_to)))
            world.integrate(u, engage=robot.engage)
        why = "signal" if stop.signum and stop.signum > 0 else "done"
        event("stopped", f"{module_id} stopped ({why})",
              {"dropped": drops.count, "steps": last_step + 1})
        token.undeclare()
        log.info("stopped (%s) after %d steps, %s", why, last_step + 1, drops.summary())
    return code
