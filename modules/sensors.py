"""What a module's sensors report: the one interface between its world side and its robot side.

The world side (:mod:`modules.world`) fills a :class:`Readings` from the truth once per step;
the robot side (:mod:`modules.robot`) decides on it alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Readings:
    """One step's sensor readings: everything the robot side sees."""

    phi: float
    """joint encoder [rad]"""
    bearings: np.ndarray | None = None
    """(3,) the tracked leader's beacons A, B, C [rad], NaN where not seen; None: no target"""
    pose: np.ndarray | None = None
    """(4,) [x, y, ψ, φ] in the target frame, from a perfect pose sensor (feedback ``truth``)"""
    latched: bool = False
    """the front coupler is latched to the tracked leader's rear coupler"""
    position: np.ndarray | None = None
    """(3,) its own [x, y, ψ] in the world, from localisation (noisy; ``avoidance.sigma``)"""
    neighbours: dict[str, np.ndarray] = field(default_factory=dict)
    """the modules within ``avoidance.range``: id → [x, y, ψ, φ] in the world (noisy, one step
    old: a stand-in for a range sensor or vehicle-to-vehicle messages)"""
    coupler_angle: float | None = None
    """driving docked in a chain: the pin's angle β = leader's rear heading − own heading [rad]
    (an encoder on the pin)"""
    leader_rear: tuple[float, float] | None = None
    """driving docked in a chain: how the leader's rear axle moves this step, (speed along its
    rear heading [m/s], rear heading rate [rad/s]) — its own message (vehicle to vehicle)"""
