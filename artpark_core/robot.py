"""Parameters of one center-articulated robot module (paper §3, DESIGN.md §1 and §4).

Plain frozen dataclasses that check their own invariants (:class:`ParamError` names the field).
The config layer validates config files against these same classes (their docstrings become
the schema's descriptions); nothing here depends on it.

Frames used throughout:

* **front frame** — origin at P, the front axle midpoint, x along the front heading ψ.
* **rear frame** — origin at R, the rear axle midpoint, x along the rear heading ψr = ψ − φ.
  Beacons are given in this frame.

Default layout (metres)::

        rear body                      front body
   coupler  B   R(A,C)     J                P   coupler
     <---- * --|------------o-------------|----> x
    -0.05 -0.04 0          l2=0.1         l1=0.1 +0.05

Beacon A = (0, +0.05), C = (0, −0.05) sit at the ends of the rear axle, B = (−0.04, 0) on the
rear bumper. Seen from the docking target frame of a follower (DESIGN.md §4; origin where the
follower's P sits when docked, +x along the leader's rear heading) with default couplers, R is at
x = 0.10, so A = (0.10, 0.05), B = (0.06, 0), C = (0.10, −0.05). The circle through A, B, C has
its centre on the x axis at x ≈ 0.111 with radius ≈ 0.051: its nearest point to the follower is
B itself (x = 0.06). Every point with x < 0.06 — the docking pose (0, 0) and the whole approach
from behind — is off that circle, at least 6 cm away at the docking pose, so three-point
resection stays well conditioned exactly where precision matters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

Point2 = tuple[float, float]

DEFAULT_BEACONS: tuple[Point2, Point2, Point2] = ((0.0, 0.05), (-0.04, 0.0), (0.0, -0.05))

_SCHEMA: dict[str, object] = {"extra": "forbid", "use_attribute_docstrings": True}
"""How a validating reader (the config layer's pydantic) treats these classes: unknown keys are
errors, attribute docstrings are field descriptions. A plain dict: no import needed here."""


class ParamError(ValueError):
    """An invalid parameter; ``field`` names it (the config layer adds it to the error path)."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name
        self.message = message


def _finite(name: str, value: float | None, *, positive: bool = True, optional: bool = False,
            upper: float | None = None) -> None:
    """ParamError unless ``value`` is a finite number (> 0, or ≥ 0 with ``positive=False``)."""
    if value is None:
        if optional:
            return
        raise ParamError(name, "must be a number")
    if not math.isfinite(value):
        raise ParamError(name, f"must be finite, got {value}")
    if positive and not value > 0:
        raise ParamError(name, f"must be > 0, got {value}")
    if not positive and value < 0:
        raise ParamError(name, f"must be >= 0, got {value}")
    if upper is not None and not value < upper:
        raise ParamError(name, f"must be < {upper}, got {value}")


@dataclass(frozen=True)
class Limits:
    """Actuator limits. ``None`` removes a limit (the paper's §6 runs use no limits)."""

    __pydantic_config__: ClassVar[dict[str, object]] = _SCHEMA

    v_max: float | None = 0.3
    """max |v| [m/s] (null: no limit)"""
    omega_max: float | None = 1.0
    """max |ω| = |φ̇| [rad/s] (null: no limit)"""
    phi_max_deg: float | None = 60.0
    """joint stop |φ| [deg], below 180 (null: no stop)"""

    def __post_init__(self) -> None:
        _finite("v_max", self.v_max, optional=True)
        _finite("omega_max", self.omega_max, optional=True)
        _finite("phi_max_deg", self.phi_max_deg, optional=True, upper=180.0)

    @property
    def phi_max(self) -> float | None:
        """Joint limit in radians, or None."""
        return None if self.phi_max_deg is None else math.radians(self.phi_max_deg)

    @classmethod
    def none(cls) -> Limits:
        """No limits at all, as in the paper's simulations."""
        return cls(v_max=None, omega_max=None, phi_max_deg=None)


AIM_FRACTION = 0.1
"""The default aim as a fraction of the position tolerance (0.5 mm of 5 mm)."""


@dataclass(frozen=True)
class Tolerance:
    """When a module counts as docked: position and heading error, checked on the truth; and
    the aim the robot side stops at on its estimate (:mod:`artpark_core.arrival`)."""

    __pydantic_config__: ClassVar[dict[str, object]] = _SCHEMA

    position: float = 0.005
    """max distance of P from the target [m]"""
    heading_deg: float = 1.0
    """max heading error [deg]"""
    aim: float | None = None
    """the robot side finishes its approach this close to the target on its estimate, then
    stops and engages the latch [m]; 0 < aim < position (null: position / 10)"""

    def __post_init__(self) -> None:
        _finite("position", self.position)
        _finite("heading_deg", self.heading_deg)
        _finite("aim", self.aim, optional=True)
        if self.aim is not None and not self.aim < self.position:
            raise ParamError("aim", f"must be < position ({self.position}), got {self.aim}")

    @property
    def aim_position(self) -> float:
        """The aim [m]: ``aim``, or ``AIM_FRACTION`` of the position tolerance."""
        return self.position * AIM_FRACTION if self.aim is None else self.aim

    @property
    def heading(self) -> float:
        """The heading tolerance in radians."""
        return math.radians(self.heading_deg)


COUPLINGS = ("pin", "rigid")
"""How latched couplers hold (:attr:`RobotParams.coupling`)."""


@dataclass(frozen=True)
class RobotParams:
    """Geometry and limits of one module.

    ``l1``: front axle P → joint J; ``l2``: joint J → rear axle R (eq. 3's lengths).
    ``front_coupler``: coupler tip ahead of P; ``rear_coupler``: coupler tip behind R.
    ``beacons``: the three rear LEDs (A, B, C) in the rear frame (origin R, x along ψr).
    """

    __pydantic_config__: ClassVar[dict[str, object]] = _SCHEMA

    l1: float = 0.1
    """front axle to joint [m]"""
    l2: float = 0.1
    """joint to rear axle [m]"""
    width: float = 0.1
    """body width [m]"""
    overhang: float = 0.03
    """body beyond each axle [m]"""
    front_coupler: float = 0.05
    """front coupler tip ahead of P [m]"""
    rear_coupler: float = 0.05
    """rear coupler tip behind R [m]"""
    beacons: tuple[Point2, Point2, Point2] = DEFAULT_BEACONS
    """beacons A, B, C in the rear frame [m]"""
    limits: Limits = field(default_factory=Limits)
    """actuator limits"""
    tolerance: Tolerance = field(default_factory=Tolerance)
    """docking tolerance"""
    coupling: str = "pin"
    """how its couplers hold once latched: ``pin`` (they turn freely about the tips: an
    assembled chain drives as one robot, :mod:`artpark_core.chain_model`) or ``rigid`` (the
    bodies fixed to each other: a chain can only translate)"""

    def __post_init__(self) -> None:
        if self.coupling not in COUPLINGS:
            raise ParamError("coupling", f"must be one of {', '.join(COUPLINGS)}, got "
                                         f"{self.coupling!r}")
        for name in ("l1", "l2", "width"):
            _finite(name, getattr(self, name))
        for name in ("overhang", "front_coupler", "rear_coupler"):
            _finite(name, getattr(self, name), positive=False)
        b = self.beacons
        if len(b) != 3 or any(len(p) != 2 for p in b):
            raise ParamError("beacons", "must be three (x, y) points")
        if not all(math.isfinite(c) for p in b for c in p):
            raise ParamError("beacons", "must be finite")
        for i in range(3):
            for j in range(i + 1, 3):
                if math.dist(b[i], b[j]) < 1e-6:
                    raise ParamError("beacons", f"beacons {i} and {j} coincide")
        # eq. 3 divides by D = l2 + l1 cos φ; DESIGN.md §1: the joint limit must keep D > 0.
        # Without a joint limit (the paper's own runs, l1 = l2) the singularity needs the robot
        # folded back on itself (§4.2), which its law never reaches.
        phi_max = self.limits.phi_max
        if phi_max is not None and self.l2 + self.l1 * math.cos(phi_max) <= 0:
            raise ParamError("limits", f"joint limit {self.limits.phi_max_deg} deg reaches the "
                                       "singularity l2 + l1*cos(phi) = 0 of eq. 3")

    def beacons_array(self) -> np.ndarray:
        """Beacons in the rear frame as a (3, 2) array."""
        return np.asarray(self.beacons, dtype=float)

    def mirrored(self) -> RobotParams:
        """The same robot seen from its rear body: l1 and l2 swapped (reversing, DESIGN §1)."""
        return self if self.l1 == self.l2 else replace(self, l1=self.l2, l2=self.l1)


PAPER_ROBOT = RobotParams(l1=0.1, l2=0.1, limits=Limits.none())
"""The robot of the paper's §6: l1 = l2 = 0.1 m, no actuator limits."""

PAPER_GAINS: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 0.01)
"""λ1..λ4 of the paper's §6."""
