"""A module's world side: its plant (the truth) and the synthetic sensors that observe it.

Everything here may look at the truth; nothing the robot side decides may. Once per swarm step
:meth:`WorldSide.sense` turns the truth of this module, of the leader it tracks and of the
modules that may stand in the way (from their published states) into the step's
:class:`Readings` — the only input of the robot side — and a
:class:`~artpark_protocol.messages.TruthView` for analysis; :meth:`WorldSide.integrate`
then advances the plant under the robot side's command.

Sensors (DESIGN.md §4):

* joint encoder — the body angle φ, exact;
* omnidirectional camera — the bearings of the leader's three rear beacons relative to the
  module's heading, Gaussian noise of ``perception.sigma_deg`` from the module's own seeded
  Generator, NaN beyond ``perception.max_range`` and, with ``perception.occlusion``, NaN where
  another module's body stands in the line of sight from P (:mod:`artpark_core.occlusion`;
  every module's latest published truth but this one's and the leader's: the beacons sit on
  the leader's own rear body); with ``perception.feedback: truth`` a perfect pose sensor
  instead (the exact state in the target frame, never occluded);
* coupler latch — closes when the robot side asks it to (its last command stopped the module
  and said *engage*, :meth:`WorldSide.integrate`) and the front coupler meets the leader's
  rear coupler: P at the leader's docking target within tolerance
  (:func:`artpark_core.dock.check_dock`, on the truth); then it stays closed. A module that
  merely passes through the tolerance, or still moves, does not latch. Latching is announced
  by a ``docked`` event that carries the errors on the truth;
* localisation and neighbour sensing (with ``avoidance.enabled``) — its own pose and the
  poses of the modules around it, noisy (:meth:`WorldSide.surroundings`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from artpark_core.contact import TOUCH, boxes
from artpark_core.dock import check_dock
from artpark_core.kinematics import (
    beacons_in_target,
    beacons_world,
    body_reach,
    docking_target,
    state_in_frame,
    to_polar,
)
from artpark_core.occlusion import hidden_beacons, near_sight_lines
from artpark_core.plant import Plant
from artpark_core.robot import RobotParams
from artpark_core.sensing import bearings
from artpark_protocol.config import SwarmConfig
from artpark_protocol.messages import Event, TruthView
from modules.sensors import Readings


def module_rng(seed: int, index: int, stream: int = 0) -> np.random.Generator:
    """The noise generator of module number ``index`` (its position in the config): stream 0
    the camera's, stream 1 localisation's (so that one does not shift the other)."""
    key = [int(seed), int(index)] + ([int(stream)] if stream else [])
    return np.random.default_rng(np.random.SeedSequence(key))


HEADING_NOISE_ARM = 0.1
"""[m] localisation's heading noise is ``avoidance.sigma`` / this [rad]: as if the heading came
from two position fixes this far apart on the robot."""


class WorldSide:
    """The truth of module ``module_id`` of ``config`` and its sensors."""

    def __init__(self, config: SwarmConfig, module_id: str) -> None:
        self.config = config
        self.id = module_id
        self.params = config.robot_for(module_id)
        self.plant = Plant(self.params, np.asarray(config.module(module_id).q0()))
        self.rng = module_rng(config.sim.seed, config.index_of(module_id))
        self.sigma = math.radians(config.perception.sigma_deg)
        self.max_range = config.perception.max_range
        self.truth_feedback = config.perception.feedback == "truth"
        self.occlusion = config.perception.occlusion
        self._polar_ref: np.ndarray | None = None
        self._tracked: str | None = None
        self.avoidance = config.avoidance
        self.loc_rng = module_rng(config.sim.seed, config.index_of(module_id), 1)
        self._engage = False
        """the last command stopped the module and asked to engage the latch"""
        self._reach = {m: body_reach(config.robot_for(m)) for m in config.module_ids}
        """how far from its P each module's bodies may reach [m]"""

    @property
    def q(self) -> np.ndarray:
        """The truth [x, y, ψ, φ] (4,), world frame."""
        return self.plant.q

    def resume(self, q: np.ndarray) -> None:
        """A restarted process takes its body over where it stands: the truth becomes ``q``
        (4,) (its last published state), and no latch is being engaged."""
        self.plant = Plant(self.params, np.asarray(q, dtype=float))
        self._engage = False

    def sees_others(self, leader: str | None) -> bool:
        """Whether :meth:`sense` would look at the other modules while tracking ``leader``: the
        camera is on and occlusion is simulated (the caller may leave them out otherwise)."""
        return leader is not None and not self.truth_feedback and self.occlusion

    def sense(self, step: int, t: float, leader: str | None, leader_q: np.ndarray | None, *,
              others: Mapping[str, np.ndarray] | None = None
              ) -> tuple[Readings, TruthView, list[Event]]:
        """The readings of step ``step`` while tracking ``leader`` (None: no target), whose
        latest truth is ``leader_q`` (4,) (None: not known yet). ``others``: the latest truths
        q (4,) of the other modules by id (None: unknown, nothing occludes); this module's own
        entry and the leader's, if there, are ignored."""
        q = self.plant.q
        truth = TruthView(phi=float(q[3]))
        if leader != self._tracked:
            self._tracked, self._polar_ref = leader, None
        if leader is None or leader_q is None:
            return Readings(phi=float(q[3])), truth, []
        lp = self.config.robot_for(leader)
        target = docking_target(np.asarray(leader_q, dtype=float), lp, self.params)
        local = state_in_frame(q, target)
        self._polar_ref = to_polar(local, ref=self._polar_ref)
        truth.target_frame = [float(x) for x in target]
        truth.e, truth.theta1, truth.theta2 = (float(x) for x in self._polar_ref[:3])
        truth.heading_error = float(local[2])
        check = check_dock(q, target, self.params.tolerance)
        if self._engage and check.docked:
            event = Event(swarm=self.config.swarm, module=self.id, step=step, sim_time=t,
                          kind="docked", text=f"docked to {leader}",
                          data={"leader": leader, "position_error": check.position_error,
                                "heading_error_deg": math.degrees(check.heading_error)})
            return Readings(phi=float(q[3]), latched=True), truth, [event]
        if self.truth_feedback:
            return Readings(phi=float(q[3]), pose=local.copy()), truth, []
        b = bearings(local[:3], beacons_in_target(lp, self.params), self.sigma, self.rng,
                     max_range=self.max_range)
        if self.occlusion and others:
            b = self._occlude(b, q, leader, np.asarray(leader_q, dtype=float), lp, others)
        return Readings(phi=float(q[3]), bearings=b), truth, []

    def surroundings(self, others: Mapping[str, np.ndarray]
                     ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Localisation and neighbour sensing: its own [x, y, ψ] and the states [x, y, ψ, φ]
        of the modules among ``others`` (their latest truths) whose P is within
        ``avoidance.range`` of its own, each with Gaussian noise of ``avoidance.sigma`` on x, y
        and sigma / :data:`HEADING_NOISE_ARM` on ψ (φ exact), drawn in config order."""
        a = self.avoidance
        sig = np.array([a.sigma, a.sigma, a.sigma / HEADING_NOISE_ARM])
        q = self.plant.q
        ids = [m for m in self.config.module_ids if m != self.id and m in others]
        # one draw, own noise first, then each known module's in config order, near or not: a
        # stable stream (the same numbers as drawing them one by one)
        noise = self.loc_rng.normal(0.0, 1.0, (1 + len(ids), 3)) * sig
        own = q[:3] + noise[0]
        if not ids:
            return own, {}
        states = np.array([others[m] for m in ids], dtype=float).reshape(-1, 4)
        sensed = states.copy()
        sensed[:, :3] += noise[1:]
        close = np.hypot(states[:, 0] - q[0], states[:, 1] - q[1]) <= a.range
        return own, {m: sensed[i] for i, m in enumerate(ids) if close[i]}

    def _occlude(self, b: np.ndarray, q: np.ndarray, leader: str, leader_q: np.ndarray,
                 lp: RobotParams, others: Mapping[str, np.ndarray]) -> np.ndarray:
        """Bearings ``b`` (3,) with NaN where another module hides the beacon from P (the noise
        was drawn already: hiding does not shift the random stream)."""
        ids = [m for m in others if m != self.id and m != leader]
        if not ids:
            return b
        states = np.array([np.asarray(others[m], dtype=float) for m in ids])  # (K, 4)
        beacons = beacons_world(leader_q, lp)
        near = near_sight_lines(q[:2], beacons, states[:, :2],
                                np.array([self._reach[m] for m in ids]) + TOUCH)
        if not near.any():
            return b  # (no body comes near a sight line: the exact test would hide nothing)
        keep = np.flatnonzero(near)
        bodies = boxes(states[keep], [self.config.robot_for(ids[i]) for i in keep])
        hidden = hidden_beacons(q[:2], beacons, bodies.reshape(-1, 4, 2))
        return np.where(hidden, np.nan, b) if hidden.any() else b

    def coupler_angle(self, leader_q: np.ndarray) -> float:
        """The pin encoder: β = the leader's rear heading − this module's heading [rad],
        wrapped, on the truth (``leader_q`` (4,): the leader's truth)."""
        return math.remainder(float(leader_q[2] - leader_q[3] - self.plant.q[2]), math.tau)

    def integrate(self, u: np.ndarray, engage: bool = False) -> None:
        """Advance the plant over one control period (``substeps`` RK4 steps, command held).

        ``engage``: the robot side asks the latch to close; it counts only with the module
        stopped (v = ω = 0: the kinematic plant then stands still), and the next
        :meth:`sense` decides it on the truth."""
        self._engage = bool(engage) and not np.any(np.asarray(u, dtype=float))
        sim = self.config.sim
        self.plant.step(u, sim.dt, sim.substeps)
