"""Angles: the one wrap of the project, and continuity (DESIGN §2).

* :func:`wrap` — to (−π, π], scalars (plain-float fast path) and arrays alike.
* :func:`mod2pi` — to [0, 2π) (the arc angles of Dubins paths).
* :func:`unwrap_to` — the representative nearest a reference (continuous θ1, θ2 of the paper).
"""

from __future__ import annotations

import math

import numpy as np

TAU = 2.0 * math.pi


def wrap(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angle(s) to (−π, π]: π − ((π − a) mod 2π). A float in, a float out.

    The mod can round up to 2π itself (π − a a tiny negative number), which would give −π;
    that end is mapped to π, so the interval holds to the last bit."""
    if isinstance(a, float | int):  # scalar fast path (the per-step loops); Python's % is np.mod
        w = math.pi - (math.pi - a) % TAU
        return math.pi if w <= -math.pi else w
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=float), TAU)
    w = np.where(w <= -np.pi, np.pi, w)
    return float(w) if np.ndim(w) == 0 else w


def mod2pi(a: float) -> float:
    """One angle to [0, 2π): a − 2π·⌊a / 2π⌋."""
    return a - TAU * math.floor(a / TAU)


def unwrap_to(a: np.ndarray | float, ref: np.ndarray | float) -> np.ndarray | float:
    """The angle equal to ``a`` modulo 2π that is nearest ``ref`` (continuous angles, DESIGN §2)."""
    if isinstance(a, float | int) and isinstance(ref, float | int):
        return ref + wrap(a - ref)
    r = np.asarray(ref, dtype=float)
    out = r + np.asarray(wrap(np.asarray(a, dtype=float) - r))
    return float(out) if np.ndim(out) == 0 else out
