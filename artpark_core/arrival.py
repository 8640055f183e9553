"""Has the robot arrived? The robot side's decision to stop and engage its coupler.

The coupler latch (world side) closes on the truth (:func:`artpark_core.dock.check_dock`), but
only when the robot side asks for it, stopped: the robot finishes its final approach on its own
estimate and then says *engage*. This module is that decision, the one implementation used by
the single-module loop (:mod:`artpark_core.closed_loop`) and by the module process alike. It
sees only the estimate ``[x, y, ψ, φ]`` in the target frame — never the truth.

With the estimated position error d = ‖(x, y)‖ and heading error |ψ| (wrapped), the robot has
arrived when |ψ| ≤ the heading tolerance and either

* **at the aim**: d ≤ ``aim`` (:attr:`artpark_core.robot.Tolerance.aim_position`, well inside
  the position tolerance), or
* **no longer improving**: d ≤ the position tolerance and the mean of d over the last
  ``window`` seconds is not ``min_gain`` below its mean over the ``window`` before
  (d̄_old − d̄_new < min_gain): the controller has done what it can (a lateral error it no
  longer corrects, or a law that stalls, like the paper's — DESIGN §3).

Means over windows, not single samples: a noisy estimate dips below its trend now and then.
When an engage fails (the latch did not close: the truth is outside the tolerance although
the estimate said otherwise), :meth:`Arrival.failed` forgets the history and holds off the
next attempt for ``retry_after`` seconds, while the controller drives on.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from artpark_core.angles import wrap
from artpark_core.robot import Tolerance


@dataclass(frozen=True)
class ArrivalTuning:
    """When "no longer improving" holds (seconds, metres). Defaults measured with
    ``bench-docking``."""

    window: float = 0.15
    """length of each of the two windows compared [s]"""
    min_gain: float = 2e-4
    """the newer window's mean error must be this much smaller to count as improving [m]"""
    retry_after: float = 1.0
    """after a failed engage, no new attempt for this long [s]"""

    def __post_init__(self) -> None:
        for name in ("window", "min_gain", "retry_after"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ArrivalTuning.{name} must be finite and > 0, got {value}")


class Arrival:
    """Per docking: feed :meth:`update` one estimate per control period ``dt``; it answers
    True when the robot should stop and engage (see the module doc)."""

    def __init__(self, tolerance: Tolerance, dt: float,
                 tuning: ArrivalTuning | None = None) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt}")
        self.tolerance = tolerance
        self.dt = float(dt)
        self.tuning = tuning or ArrivalTuning()
        self.n = max(1, round(self.tuning.window / self.dt))
        """samples per window"""
        self._d: deque[float] = deque(maxlen=2 * self.n)
        self._hold_off = 0
        self.attempts = 0
        """engages asked for so far"""
        self.reason = ""
        """why the last True: "aim" or "stalled" ("" before)"""

    def reset(self) -> None:
        """A new docking: forget everything."""
        self._d.clear()
        self._hold_off = 0
        self.attempts = 0
        self.reason = ""

    def failed(self) -> None:
        """The engage asked for did not latch: forget the history, wait ``retry_after``."""
        self._d.clear()
        self._hold_off = max(1, round(self.tuning.retry_after / self.dt))

    def stalled(self) -> bool:
        """Two full windows of d, the newer mean not ``min_gain`` below the older."""
        if len(self._d) < 2 * self.n:
            return False
        d = np.fromiter(self._d, dtype=float, count=2 * self.n)
        return float(d[: self.n].mean() - d[self.n:].mean()) < self.tuning.min_gain

    def update(self, estimate: np.ndarray) -> bool:
        """Estimate (4,) [x, y, ψ, φ] in the target frame → arrived (stop and engage)?

        A non-finite estimate (none yet, lost) is never arrived and breaks the history.
        """
        s = np.asarray(estimate, dtype=float)
        if not np.all(np.isfinite(s[:3])):
            self._d.clear()
            return False
        d = math.hypot(float(s[0]), float(s[1]))
        self._d.append(d)
        if self._hold_off > 0:
            self._hold_off -= 1
            return False
        tol = self.tolerance
        if abs(float(wrap(s[2]))) > tol.heading:
            return False
        if d <= tol.aim_position:
            self.reason = "aim"
        elif d <= tol.position and self.stalled():
            self.reason = "stalled"
        else:
            return False
        self.attempts += 1
        return True
