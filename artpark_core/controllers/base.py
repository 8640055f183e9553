"""The controller interface: estimate in the target frame → (v, ω); the common saturation."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from artpark_core.robot import RobotParams


class Controller(ABC):
    """A parking controller.

    ``command(state)`` takes the estimated state in the target frame, ``[x, y, psi, phi]``
    (pose of P and front heading relative to the target; φ from the joint encoder) and returns
    the command ``(v, omega)``. It respects ``params.limits`` itself (the plant clips as well).
    Controllers may keep memory between calls (continuous angles, stages); ``reset`` clears it.
    """

    name: ClassVar[str] = "?"
    default_gains: ClassVar[tuple[float, ...]] = ()

    beyond_free: bool = True
    """Whether the floor beyond the target (x > 0 in its frame) is free. Docking to a leader it
    is not: the leader's body stands there, so a controller that could reach the pose from
    that side (``docking`` reversing in) must come from behind (x < 0) instead. :meth:`reset`
    leaves it as it is; ``paper`` ignores it."""

    def __init__(self, params: RobotParams, gains: Sequence[float] | None = None) -> None:
        self.params = params
        g = tuple(float(x) for x in (self.default_gains if gains is None else gains))
        if len(g) != len(self.default_gains):
            raise ValueError(
                f"controller {self.name!r} takes {len(self.default_gains)} gains, got {len(g)}"
            )
        if any(not np.isfinite(x) or x <= 0 for x in g):
            raise ValueError(f"controller {self.name!r}: gains must be finite and > 0, got {g}")
        self.gains = g

    def reset(self, polar0: np.ndarray | None = None) -> None:
        """Forget memory. ``polar0`` ([e, θ1, θ2, φ]) seeds continuous angles where used."""
        return None  # stateless by default

    @abstractmethod
    def command(self, state: np.ndarray) -> tuple[float, float]:
        """Estimated target-frame state [x, y, ψ, φ] (4,) → (v, ω)."""

    def progress(self, state: np.ndarray) -> float:
        """How far the controller still has to go, in its own measure (it falls towards 0 as the
        module docks): V of eq. 9 for ``paper``, the remaining path length [m] for ``docking``;
        NaN if it has none."""
        return float("nan")


def saturate_common(v: float, omega: float, params: RobotParams) -> tuple[float, float]:
    """Scale (v, ω) by one common factor c ≥ 1 so that both are within the limits.

    For ``paper`` this keeps V̇ = −(A² + B²)/c ≤ 0 (DESIGN §3), unlike clipping each input.
    """
    lim = params.limits
    c = 1.0
    if lim.v_max is not None:
        c = max(c, abs(v) / lim.v_max)
    if lim.omega_max is not None:
        c = max(c, abs(omega) / lim.omega_max)
    return v / c, omega / c

