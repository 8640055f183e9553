"""One module parking at a fixed target: plant + feedback + controller (paper §§3–6).

The target frame is the world frame here: the target at the origin, docking direction +x.
Feedback ``truth`` hands the controller the true state; ``beacons`` measures bearings to the
three beacons (with optional noise), resects, and reads φ from the joint encoder.

:func:`simulate` runs a fixed-step loop (zero-order hold of the command over each ``dt``, RK4
plant); :mod:`artpark_core.section6` integrates the paper's own closed loop as the reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from artpark_core.arrival import Arrival
from artpark_core.controllers.base import Controller
from artpark_core.dock import ORIGIN, DockCheck, check_dock, is_docked
from artpark_core.estimation import Estimator, ResectionEstimator
from artpark_core.kinematics import beacons_in_target, from_polar, to_polar
from artpark_core.plant import Plant
from artpark_core.robot import RobotParams, Tolerance
from artpark_core.sensing import bearings as measure_bearings

Feedback = Literal["truth", "beacons"]


@dataclass
class Trajectory:
    """A simulated parking manoeuvre; every array has one entry per sample, shape (K,).

    ``v``, ``omega`` are the commands the controller issued at ``t`` (held until the next
    sample); e, θ1, θ2 are the truth's continuous polar coordinates; ``progress`` is the
    controller's progress measure (:meth:`Controller.progress`: eq. 9's V for ``paper``) on its
    estimate; ``est`` (K, 4) the estimate it acted on; ``resection_quality`` the geometry of the
    estimator's resection that step (NaN with truth feedback or none done).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    phi: np.ndarray
    e: np.ndarray
    theta1: np.ndarray
    theta2: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    progress: np.ndarray
    est: np.ndarray
    resection_quality: np.ndarray
    docked: bool = False
    time_to_dock: float | None = None
    tolerance: Tolerance = field(default_factory=Tolerance)

    @property
    def final_check(self) -> DockCheck:
        """The docking check (:func:`artpark_core.dock.check_dock`) of the last sample's truth."""
        q = np.array([self.x[-1], self.y[-1], self.psi[-1], self.phi[-1]])
        return check_dock(q, ORIGIN, self.tolerance)


MAX_SAMPLES = 1_000_000
"""Steps of one :func:`simulate` run (duration / dt): the trajectory keeps 16 floats a step, so
this is 128 MB — 166 times the default 60 s at 0.01 s, and 16 times the 0.001 s the paper's
unlimited law may need."""


def simulate(
    params: RobotParams,
    controller: Controller,
    start: np.ndarray,
    *,
    duration: float = 60.0,
    dt: float = 0.01,
    feedback: Feedback = "truth",
    sigma: float = 0.0,
    rng: np.random.Generator | None = None,
    hold: bool = True,
    tolerance: Tolerance | None = None,
    estimator: Estimator | None = None,
    stop_when_docked: bool = False,
    arrival: Arrival | None = None,
) -> Trajectory:
    """Park from ``start`` = polar [e, θ1, θ2, φ] (the paper's convention) for ``duration``.

    ``hold``: the coupler latch is on. The robot side decides on its estimate alone when it has
    arrived (:class:`artpark_core.arrival.Arrival`: at the aim, or no longer improving inside
    the tolerance), commands v = ω = 0 and asks to engage; at the next sample the latch (the
    world side) closes if the truth is within ``tolerance`` (default ``params.tolerance``,
    :func:`artpark_core.dock.check_dock`) — the module is docked and holds still from then on —
    else the robot drives on (:meth:`Arrival.failed`). ``hold=False``: no latch and no
    arrival, the controller runs the whole ``duration``; ``time_to_dock`` is then the first
    time the truth is within tolerance. ``stop_when_docked`` ends the run at docking (for Monte
    Carlo). ``estimator`` (beacon feedback) defaults to :class:`ResectionEstimator`;
    ``arrival`` defaults to ``Arrival(tol, dt)``.
    """
    if not (dt > 0 and duration > 0 and math.isfinite(dt) and math.isfinite(duration)):
        raise ValueError("dt and duration must be finite and > 0")
    if duration / dt > MAX_SAMPLES:
        raise ValueError(f"duration / dt = {duration / dt:.3g} steps; at most {MAX_SAMPLES:,}")
    if feedback not in ("truth", "beacons"):
        raise ValueError(f"feedback must be 'truth' or 'beacons', got {feedback!r}")
    if sigma > 0 and rng is None:
        raise ValueError("bearing noise needs an explicit numpy Generator (rng)")
    tol = tolerance or params.tolerance
    start = np.asarray(start, dtype=float)
    plant = Plant(params, from_polar(start))
    controller.reset(start)
    beacons = beacons_in_target(params, params)
    if feedback == "beacons":
        est = estimator or ResectionEstimator(params, beacons)
        est.reset(None)
    n = int(round(duration / dt))
    rows = np.full((n + 1, 11), np.nan)  # t x y psi phi e th1 th2 v omega progress
    ests = np.full((n + 1, 4), np.nan)
    quality = np.full(n + 1, np.nan)
    arrive = arrival or Arrival(tol, dt)
    arrive.reset()
    polar_ref = start
    u = np.zeros(2)
    engage = False  # the robot side asked, stopped, to engage the latch
    docked_at: float | None = None
    k_end = n
    for k in range(n + 1):
        t = k * dt
        q = plant.q
        polar_ref = to_polar(q, ref=polar_ref)
        if docked_at is None and (engage or not hold) and is_docked(q, ORIGIN, tol):
            docked_at = t  # world side: the latch closes, decided on the truth
        elif engage:
            arrive.failed()  # robot side: it did not latch, drive on
        engage = False
        if feedback == "truth":
            estimate = q.copy()
        else:
            b = measure_bearings(q[:3], beacons, sigma, rng)
            estimate = est.update(b, float(q[3]), u, dt)
            quality[k] = est.resection_quality
        if docked_at is not None and hold:
            u = np.zeros(2)
            value = float("nan")
        elif hold and arrive.update(estimate):
            u, engage = np.zeros(2), True
            value = controller.progress(estimate)
        else:
            u = np.asarray(controller.command(estimate), dtype=float)
            value = controller.progress(estimate)
        rows[k] = (t, *q, *polar_ref[:3], u[0], u[1], value)
        ests[k] = estimate
        if stop_when_docked and docked_at is not None:
            k_end = k
            break
        if k < n:
            plant.step(u, dt)
    rows, ests, quality = rows[: k_end + 1], ests[: k_end + 1], quality[: k_end + 1]
    return Trajectory(
        *(rows[:, i] for i in range(11)),
        est=ests,
        resection_quality=quality,
        docked=docked_at is not None
        and (hold or stop_when_docked or is_docked(plant.q, ORIGIN, tol)),
        time_to_dock=docked_at,
        tolerance=tol,
    )
