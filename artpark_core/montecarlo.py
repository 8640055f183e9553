"""Monte Carlo docking: random starts, one run per start, statistics (``bench-docking``).

Pure: numpy only, every random draw from an explicit ``numpy.random.Generator`` (or a seed
sequence derived from one seed), no I/O. Parallel execution lives in the CLI
(``artpark_swarm.bench_docking``); :func:`run_start` is a plain top-level function so that a
"spawn" worker pool can call it.

Success: the truth at the end of the run is within the position and heading
tolerance of the target (default 5 mm, 1°) **and** |φ| ≤ ``phi_ok`` (5°). The runs use
``hold=True``: the latch closes when the robot, stopped on its estimate at the aim or no longer
improving (:mod:`artpark_core.arrival`), asks and the truth is within tolerance; once docked
the module holds still (v = ω = 0), so the truth cannot move
afterwards and the run may end at docking (``stop_when_docked``) — the final state *is* the
docked state. Runs that never dock go the full duration.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from artpark_core.closed_loop import Trajectory, simulate
from artpark_core.controllers import make_controller
from artpark_core.estimation import make_estimator
from artpark_core.kinematics import beacons_in_target
from artpark_core.robot import RobotParams

E_RANGE = (0.5, 5.0)
"""e0 is drawn uniformly from this range [m]."""
PHI0_MAX_DEG = 30.0
"""φ0 is drawn uniformly from ±this [deg]."""
PHI_OK_DEG = 5.0
"""Success needs the final |φ| at most this [deg] (a docked module keeps its body angle)."""


def random_starts(n: int, rng: np.random.Generator, e_range: tuple[float, float] = E_RANGE,
                  phi0_max_deg: float = PHI0_MAX_DEG) -> np.ndarray:
    """(n, 4) polar starts [e, θ1, θ2, φ]: e ~ U[e_range], θ1, θ2 ~ U(−π, π], φ ~ U[±φ0_max]."""
    if n < 1:
        raise ValueError(f"need at least one start, got n={n}")
    e = rng.uniform(e_range[0], e_range[1], n)
    th1 = rng.uniform(-math.pi, math.pi, n)
    th2 = rng.uniform(-math.pi, math.pi, n)
    phi = rng.uniform(-math.radians(phi0_max_deg), math.radians(phi0_max_deg), n)
    return np.stack([e, th1, th2, phi], axis=-1)


@dataclass(frozen=True)
class RunSpec:
    """Everything one run needs (picklable for a spawn pool)."""

    controller: str
    estimator: str | None
    """None: truth feedback; else the estimator's name with beacon feedback."""
    sigma: float
    """Bearing noise std [rad]."""
    duration: float = 60.0
    dt: float = 0.01
    seed: int = 0
    params: RobotParams | None = None


@dataclass(frozen=True)
class RunResult:
    """Outcome of one start. Angles in radians, distances in metres."""

    index: int
    start: tuple[float, float, float, float]
    success: bool
    docked: bool
    time_to_dock: float | None
    time_ratio: float | None
    """T / (e0 / v_max): 1 is the straight line at full speed."""
    final_position_error: float
    final_heading_error: float
    final_phi: float
    peak_phi: float
    final_state: tuple[float, float, float, float]

    def to_dict(self) -> dict:
        return asdict(self)


def evaluate(traj: Trajectory, index: int, start: np.ndarray, v_max: float,
             phi_ok: float = math.radians(PHI_OK_DEG)) -> RunResult:
    """Success and figures of one trajectory (final = last sample, on the truth)."""
    check = traj.final_check
    pos, head = check.position_error, check.heading_error
    final_phi = float(traj.phi[-1])
    success = bool(check.docked and abs(final_phi) <= phi_ok)
    t = traj.time_to_dock
    ratio = None if (t is None or not success) else float(t / (float(start[0]) / v_max))
    return RunResult(
        index=index,
        start=tuple(float(c) for c in start),
        success=success,
        docked=bool(traj.docked),
        time_to_dock=None if t is None else float(t),
        time_ratio=ratio,
        final_position_error=pos,
        final_heading_error=head,
        final_phi=final_phi,
        peak_phi=float(np.max(np.abs(traj.phi))),
        final_state=(float(traj.x[-1]), float(traj.y[-1]), float(traj.psi[-1]), final_phi),
    )


def simulate_start(spec: RunSpec, index: int, start: np.ndarray) -> Trajectory:
    """One closed-loop run of ``spec`` from polar ``start``; noise from seed (spec.seed, index)."""
    params = spec.params or RobotParams()
    controller = make_controller(spec.controller, params)
    rng = np.random.default_rng([spec.seed, index])
    if spec.estimator is None:
        return simulate(params, controller, start, duration=spec.duration, dt=spec.dt,
                        feedback="truth", hold=True, stop_when_docked=True)
    # the filter's R matches the simulated noise
    est = make_estimator(spec.estimator, params, beacons_in_target(params, params), spec.sigma)
    return simulate(params, controller, start, duration=spec.duration, dt=spec.dt,
                    feedback="beacons", sigma=spec.sigma, rng=rng, hold=True,
                    estimator=est, stop_when_docked=True)


def run_start(spec: RunSpec, index: int, start: Sequence[float]) -> RunResult:
    """:func:`simulate_start` then :func:`evaluate` (the worker function of the bench)."""
    s = np.asarray(start, dtype=float)
    params = spec.params or RobotParams()
    v_max = params.limits.v_max if params.limits.v_max is not None else 0.3
    return evaluate(simulate_start(spec, index, s), index, s, v_max)


def _pct(values: np.ndarray, q: float) -> float | None:
    return None if values.size == 0 else float(np.percentile(values, q))


def summarize(results: Sequence[RunResult]) -> dict:
    """Per-controller statistics (one controller's JSON row of ``bench-docking``; degrees).

    ``time_ratio_*`` over successes; final errors and φ over all runs (p95; the position error
    also its median) [m]; ``docked_rate``
    counts pose-only docking (5 mm, 1°) whatever the body angle; ``failures`` the indices of
    failing starts.
    """
    ok = [r for r in results if r.success]
    ratios = np.array([r.time_ratio for r in ok if r.time_ratio is not None])
    phi = np.degrees(np.abs([r.final_phi for r in results]))
    pos = np.array([r.final_position_error for r in results])
    head = np.degrees([r.final_heading_error for r in results])
    peak = np.degrees([r.peak_phi for r in results])
    n = len(results)
    return {
        "n": n,
        "successes": len(ok),
        "success_rate": len(ok) / n if n else float("nan"),
        "docked_rate": sum(r.docked for r in results) / n if n else float("nan"),
        "time_ratio_median": _pct(ratios, 50),
        "time_ratio_p95": _pct(ratios, 95),
        "final_phi_deg_p95": _pct(phi, 95),
        "final_position_error_median": _pct(pos, 50),
        "final_position_error_p95": _pct(pos, 95),
        "final_heading_error_deg_p95": _pct(head, 95),
        "peak_phi_deg_p95": _pct(peak, 95),
        "peak_phi_deg_max": _pct(peak, 100),
        "failures": [r.index for r in results if not r.success],
    }
