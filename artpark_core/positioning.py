"""Bearing-only positioning from three beacons (paper §5, eqs 20–27; DESIGN.md §4).

A robot at pose ``[x, y, psi]`` (P and heading ψ, in the target frame) measures the bearing of
each of three beacons relative to its heading (the measurement model h is
:mod:`artpark_core.sensing`). From the three bearings it recovers its pose by three-point
resection:

* :func:`resect` — the general solver for any layout: ToTal (Pierlot & Van Droogenbroeck,
  "A New Three Object Triangulation Algorithm for Mobile Robot Positioning", IEEE T-RO 2014),
  vectorised, with a reliability measure (:func:`quality`) and NaN where the pose is unusable.
* :func:`resect_paper` — the paper's own closed form, eqs 20–26, for its layout (B on the y axis);
  :func:`paper_eq27` — the paper's eq 27 polar quantities, with its own signs.

Shapes: poses (N, 3) or (3,); bearings (N, 3) or (3,) in beacon order (A, B, C); beacons (3, 2).

Two paths, one semantics. (N, 3) inputs go through the numpy code; a single (3,) bearing
triple — the per-step call of a closed loop or a module process — goes through plain Python
floats and :mod:`math` (``_*_one``), which avoids numpy's per-call overhead on tiny arrays. Both
paths share the validation (:mod:`artpark_core.sensing`), the ToTal
core (:func:`_total_offset`) and the noise-gain core (:func:`_gain_terms`), and agree with each
other to rounding (tests/test_positioning.py checks ≤ 1e-12, including NaN and gating cases).

The vector ``resect`` solves in chunks (:func:`_resect_many`): a homogeneous form of ToTal with
every pose's gates folded into three comparisons (:func:`_resect_chunk`), for every pose whose
answer is well conditioned; the others — near or on the circle through the beacons, far away,
next to a beacon, NaN bearings, bearings no pose reproduces — go through the reordered ToTal and
the explicit gates (:func:`_resect_careful`), the same arithmetic as the scalar path, so the two
paths still agree to rounding where rounding is amplified.

Conditioning (why ``quality`` exists). No solver can fix the pose on the circle through the
three beacons: every point of that circle sees each pair of beacons under the same angle
(inscribed angle theorem), so the bearings do not determine where on it the robot is. Near the
circle, and far from the beacons, small bearing errors give large position errors; the
first-order gain is :func:`position_gain`. Far away (distance r ≫ beacon spacing L) the beacons
subtend angles ≈ L/r, and moving the robot by δ changes them by ≈ L·δ/r², so a bearing error σ
gives a position error ≈ σ·r²/L: **relative** accuracy falls with (r/L)², i.e. quality ∝ (L/r)².
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeVar

import numpy as np

from artpark_core.angles import TAU, wrap
from artpark_core.sensing import PAIRS, Points, as_rows, check_beacons, pair_d2

QUALITY_MIN = 1e-6
"""Poses whose :func:`quality` is below this are returned as NaN (unusable).

``quality`` = L / g, with g the position error per radian of bearing noise (:func:`position_gain`)
and L the beacon spacing (:func:`beacon_spacing`). Below 1e-6 a bearing error of 1 mrad already
moves the estimate by more than a thousand beacon spacings. For the default layout that is a band
of relative width ≈ 1e-6 around the circle through the beacons (quality between 0.2 and 2 times
the relative clearance |ρ − R|/R near it), or a distance r beyond ≈ 600 spacings (quality
≈ 0.38 (L/r)² far away). Noise-free, poses just above the threshold are still recovered to
≈ 2e-9 relative, and to ≈ 1e-12 away from the circle. Callers with noisy bearings (std σ)
should expect a position error ≈ σ·L/quality (:func:`position_error_std`) and may gate more
strictly.
"""

RESIDUAL_MAX = 1e-10
"""A solved pose whose predicted bearings miss the measured ones by more than this [rad] is a
numerical breakdown: quality 0, NaN pose. Three bearings fix three unknowns, so a genuine solution
reproduces them to rounding (measured ≤ 1e-13 rad, noisy or not). On the circle the solver's 0/0
can land anywhere; a landing point that passes the :data:`QUALITY_MIN` gate is at relative
clearance ≳ 5e-7 from the circle, where the subtended angles differ from the measured ones by far
more than 1e-10 rad — so garbage cannot pass both gates."""

GAIN_MAX = 100.0
"""The chunked vector path (:func:`_resect_chunk`) answers a pose itself only where a bearing
error moves the position by at most about this many times the error [rad] times max(distance,
beacon spacing L) — |w| ≥ L/GAIN_MAX in its terms (quality = L·|w|/√Σ there). Then rounding
(≈ 1e-16) moves the answer by ≲ 1e-14 relative and the pose reproduces its bearings to far
below :data:`RESIDUAL_MAX`. The other poses — within a relative clearance of ~1e-2 of the
circle through the beacons, or beyond ~65 spacings for the default layout (collinear beacons:
much nearer) — go through :func:`_resect_careful`."""

BEACON_MARGIN = 0.1
"""…and only where |PA|·|PB| and |PB|·|PC| ≥ (BEACON_MARGIN·L)² for the solved position P and
beacons A, B, C: that keeps P ≳ 1e-2 L off every beacon near the layout and ≳ 1e-4 L at the far
end of the range above. Next to a beacon its bearing says little and the explicit residual gate
may trip on rounding (residual ≈ position rounding / distance), so those poses take the careful
path too; away from them the chunked poses reproduce their bearings to ≲ 1e-12 rad."""

_CHUNK = 8192
"""Poses per chunk of :func:`_resect_many`: its 16 work rows (8 bytes per pose each, ≈ 1 MB)
stay in a typical L2 cache, and numpy's per-call overhead (≈ 30 calls a chunk) is spread over
enough poses (measured here: 16384–32768 no faster, 4096 slower)."""

AT_BEACON = 1e-6
"""A solved position nearer than this × the beacon spacing L to a beacon is unusable
(quality 0, NaN pose), on both paths alike. A beacon lies on the circle through the three
beacons, where no resection can be trusted; at it, the bearing of that beacon is undefined
(atan2(0, 0)), so whether the residual gate passed depended on the last bit of the solved
position — in which numpy's and the math module's tan may differ — and the scalar and vector
paths could disagree on NaN (measured: 19 of 15,000 random layouts before this gate)."""

SIN_BETA_MIN = 1e-9
"""|sin β| below this makes eq. 26 (division by sin β) unusable in :func:`resect_paper`."""

PAPER_B_X_TOL = 1e-12
"""|x_B| (relative to the beacon spacing) beyond which a layout is not the paper's (eq. 20)."""


_NEXT = np.array([1, 2, 0])
"""Index of the next beacon, cyclically (pairs 0–1, 1–2, 2–0)."""


F = TypeVar("F", float, np.ndarray)
"""A float (scalar path) or an (N,) array (vector path), in the shared arithmetic cores."""


def beacon_spacing(beacons: np.ndarray) -> float:
    """L, the layout's length scale: RMS of the three pairwise beacon distances [m]."""
    return _spacing(np.asarray(beacons, dtype=float).tolist())


def _spacing(pts: Points) -> float:
    """:func:`beacon_spacing` of beacons given as floats."""
    return math.sqrt(sum(pair_d2(pts)) / 3.0)


# ---------------------------------------------------------------------------------------------
# conditioning


def _gain_squared(xy: np.ndarray, b: np.ndarray) -> np.ndarray:
    """g² (N,) of :func:`position_gain` at positions xy (N, 2); inf where singular."""
    dx = b[None, :, 0] - xy[:, 0:1]  # (N, 3)
    dy = b[None, :, 1] - xy[:, 1:2]
    r2 = dx * dx + dy * dy
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # at a beacon: inf/NaN
        # gradient of bearing_i w.r.t. (x, y): (dy, −dx) / r²
        f2, det = _gain_terms(dy.T / r2.T, -dx.T / r2.T)
        return f2 / (det * det)


def _gain_terms(gx: Sequence[F] | np.ndarray, gy: Sequence[F] | np.ndarray) -> tuple[F, F]:
    """(f², det) with g² = f²/det² (:func:`position_gain`), from the bearing gradients
    (gx_i, gy_i) of the three beacons — floats (scalar path) or (N,) arrays (vector path)."""
    gx0, gx1, gx2 = gx
    gy0, gy1, gy2 = gy
    # heading eliminated by differences: A δp = (δβ0 − δβ1, δβ1 − δβ2), A rows g0 − g1, g1 − g2
    a00, a01 = gx0 - gx1, gy0 - gy1
    a10, a11 = gx1 - gx2, gy1 - gy2
    det = a00 * a11 - a01 * a10
    # δp = adj(A) Δ δβ / det, Δ = [[1, −1, 0], [0, 1, −1]]; ‖adj(A) Δ‖_F² = |c0|²+|c1−c0|²+|c1|²
    c0x, c0y = a11, -a10
    c1x, c1y = -a01, a00
    ex, ey = c1x - c0x, c1y - c0y
    f2 = c0x * c0x + c0y * c0y + ex * ex + ey * ey + c1x * c1x + c1y * c1y
    return f2, det


def position_gain(xy: np.ndarray, beacons: np.ndarray) -> np.ndarray:
    """First-order position error per radian of bearing noise at positions xy (N, 2) → (N,) [m].

    g = ‖∂(x, y)/∂(β_A, β_B, β_C)‖_F (heading eliminated): with independent bearing errors of
    std σ, the RMS position error is ≈ σ·g. g = ∞ on the circle through the beacons (the
    Jacobian is singular there) and grows as r²/L far away.
    """
    b = check_beacons(beacons, "positioning.position_gain")
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    return np.sqrt(_gain_squared(xy, b))


def quality(xy: np.ndarray, beacons: np.ndarray) -> np.ndarray:
    """Scale-free reliability of a resection at positions xy (N, 2) → (N,), ≥ 0, larger = better.

    quality = L / g (:func:`beacon_spacing`, :func:`position_gain`): 0 on the circle through the
    beacons, O(1) among them, ≈ (L/r)² far away (r = distance). It plays the role of ToTal's
    |D| reliability, but is the actual noise gain and therefore comparable across layouts and
    distances; NaN positions give 0.
    """
    b = check_beacons(beacons, "positioning.quality")
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    return _quality(xy, b)


def _quality(xy: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:func:`quality` at positions xy (N, 2); 0 where not finite."""
    with np.errstate(divide="ignore", invalid="ignore"):
        q = beacon_spacing(b) / np.sqrt(_gain_squared(xy, b))
    return np.where(np.isfinite(q), q, 0.0)


def _quality_one(x: float, y: float, pts: Points) -> float:
    """:func:`quality` at one position, in floats; 0 where the vector path's is not finite
    (at a beacon, on the circle: det = 0)."""
    gx, gy = [], []
    for bx, by in pts:
        dx, dy = bx - x, by - y
        r2 = dx * dx + dy * dy
        if r2 == 0.0:
            return 0.0
        gx.append(dy / r2)
        gy.append(-dx / r2)
    f2, det = _gain_terms(gx, gy)
    dd = det * det
    if not (dd > 0.0 and f2 > 0.0):
        return 0.0
    q = _spacing(pts) / math.sqrt(f2 / dd)
    return q if math.isfinite(q) else 0.0


def position_error_std(q: np.ndarray | float, sigma: float, beacons: np.ndarray) -> np.ndarray:
    """Expected RMS position error [m] of a resection of quality ``q`` under bearing noise σ."""
    with np.errstate(divide="ignore"):
        return sigma * beacon_spacing(beacons) / np.asarray(q, dtype=float)


# ---------------------------------------------------------------------------------------------
# ToTal


def _total_position(alpha: np.ndarray, b: np.ndarray) -> np.ndarray:
    """ToTal (Pierlot & Van Droogenbroeck 2014): positions (N, 2) from bearings (N, 3).

    The published steps: beacon coordinates relative to beacon 2, T12 = cot(α2 − α1),
    T23 = cot(α3 − α2), T31 = (1 − T12·T23)/(T12 + T23), the modified circle centres
    (x'12, y'12), (x'23, y'23), (x'31, y'31), k'31, the determinant D of the centre differences,
    and x_R = x2 + k'31 (y'12 − y'23)/D, y_R = y2 + k'31 (x'23 − x'12)/D.

    Two numerical choices of ours (the method's special cases):

    * cot(α_ij) is infinite when the robot is on the line through beacons i and j. Each pose's
      beacons are therefore cycled so that the pair with the smallest |sin α_ij| becomes the
      pair 3–1, whose cot is never evaluated; T12 and T23 then stay finite.
    * T31 = n/m with n = 1 − T12·T23, m = T12 + T23 may still be infinite (m = 0). k'31 and D
      are both affine in T31, so their ratio is evaluated homogeneously:
      k'31/D = (m·k0 + n·k1)/(m·D0 + n·D1) — no division by m.

    D = 0 exactly on the circle through the beacons: the positions are then inf/NaN (the caller
    gates on :func:`quality`). This is the careful path of the vector ``resect``
    (:func:`_resect_careful`): the arithmetic of the scalar path, pose by pose.
    """
    n_pose = alpha.shape[0]
    # angle subtended by each pair (i, i+1): α_{i+1} − α_i
    diff = alpha[:, _NEXT] - alpha  # columns: (0→1), (1→2), (2→0)
    worst = np.argmin(np.abs(np.sin(diff)), axis=1)  # this pair becomes "3–1"
    # cyclic order with pair `worst` last: worst = k → start at k + 1
    start = (worst + 1) % 3
    order = (start[:, None] + np.arange(3)[None, :]) % 3  # (N, 3)
    bb = b[order]  # (N, 3, 2)
    aa = np.take_along_axis(alpha, order, axis=1)

    x2, y2 = bb[:, 1, 0], bb[:, 1, 1]
    x1, y1 = bb[:, 0, 0] - x2, bb[:, 0, 1] - y2
    x3, y3 = bb[:, 2, 0] - x2, bb[:, 2, 1] - y2
    with np.errstate(divide="ignore", invalid="ignore"):
        t12 = 1.0 / np.tan(aa[:, 1] - aa[:, 0])
        t23 = 1.0 / np.tan(aa[:, 2] - aa[:, 1])
        ox, oy = _total_offset(x1, y1, x3, y3, t12, t23)
    out = np.empty((n_pose, 2))
    out[:, 0], out[:, 1] = x2 + ox, y2 + oy
    return out


def _total_position_one(alpha: Sequence[float], pts: Points) -> tuple[float, float] | None:
    """:func:`_total_position` for one finite bearing triple, in floats; None where the vector
    path's position is not finite (D = 0 on the circle, or a division by zero)."""
    sines = [abs(math.sin(alpha[j] - alpha[i])) for i, j in PAIRS]
    worst = sines.index(min(sines))  # the first minimum, as np.argmin
    i0, i1, i2 = (worst + 1) % 3, (worst + 2) % 3, worst
    (x1, y1), (x2, y2), (x3, y3) = pts[i0], pts[i1], pts[i2]
    try:
        t12 = 1.0 / math.tan(alpha[i1] - alpha[i0])
        t23 = 1.0 / math.tan(alpha[i2] - alpha[i1])
        ox, oy = _total_offset(x1 - x2, y1 - y2, x3 - x2, y3 - y2, t12, t23)
    except ZeroDivisionError:
        return None
    x, y = x2 + ox, y2 + oy
    return (x, y) if math.isfinite(x) and math.isfinite(y) else None


def _total_offset(x1: F, y1: F, x3: F, y3: F, t12: F, t23: F) -> tuple[F, F]:
    """ToTal's steps after the cotangents: the robot's position relative to beacon 2.

    Beacons 1 and 3 relative to beacon 2, T12 = cot(α2 − α1), T23 = cot(α3 − α2) → (x_R − x2,
    y_R − y2); plain arithmetic, shared by the scalar path (floats) and the vector path (arrays).
    """
    n31 = 1.0 - t12 * t23
    m31 = t12 + t23
    x12, y12 = x1 + t12 * y1, y1 - t12 * x1
    x23, y23 = x3 - t23 * y3, y3 + t23 * x3
    # x'31 = p + T31·q (and y'31 likewise), k'31 = k0 + T31·k1
    x31p, x31q = x3 + x1, y3 - y1
    y31p, y31q = y3 + y1, -(x3 - x1)
    k0 = x1 * x3 + y1 * y3
    k1 = x1 * y3 - x3 * y1
    # D = (x'12 − x'23)(y'23 − y'31) − (y'12 − y'23)(x'23 − x'31) = D0 + T31·D1
    dxc, dyc = x12 - x23, y12 - y23
    d0 = dxc * (y23 - y31p) - dyc * (x23 - x31p)
    d1 = -dxc * y31q + dyc * x31q
    ratio = (m31 * k0 + n31 * k1) / (m31 * d0 + n31 * d1)  # = k'31 / D
    return ratio * dyc, -(ratio * dxc)


def _heading(xy: np.ndarray, alpha: np.ndarray, b: np.ndarray) -> np.ndarray:
    """ψ (N,) from positions and bearings: each beacon gives atan2(to beacon) − bearing; the three
    are averaged as unit vectors weighted by the beacon distance (a position error δ tilts a
    beacon's direction by δ/r, so near beacons are weighted down). Wrapped to (−π, π]."""
    dx = b[None, :, 0] - xy[:, 0:1]
    dy = b[None, :, 1] - xy[:, 1:2]
    c, s = np.cos(alpha), np.sin(alpha)
    # (dx + i dy)·exp(−i α) = r·exp(i(direction − α)) = r·exp(iψ)
    re = np.sum(dx * c + dy * s, axis=1)
    im = np.sum(dy * c - dx * s, axis=1)
    psi = np.arctan2(im, re)  # in [−π, π]: −π (a heading just past π, rounded) → π, not wrap(),
    return np.where(psi == -np.pi, np.pi, psi)  # whose π − mod(π − ψ) moves others by an ulp


def _heading_one(x: float, y: float, alpha: Sequence[float], pts: Points) -> float:
    """:func:`_heading` for one position, in floats."""
    re = im = 0.0
    for (bx, by), a in zip(pts, alpha, strict=True):
        dx, dy = bx - x, by - y
        c, s = math.cos(a), math.sin(a)
        re += dx * c + dy * s
        im += dy * c - dx * s
    psi = math.atan2(im, re)  # as in _heading: only −π needs mapping
    return math.pi if psi == -math.pi else psi


def _residual(poses: np.ndarray, alpha: np.ndarray, b: np.ndarray) -> np.ndarray:
    """max_i |wrap(measured bearing_i − bearing_i predicted from the pose)| (N,) [rad]."""
    dx = b[None, :, 0] - poses[:, 0:1]
    dy = b[None, :, 1] - poses[:, 1:2]
    pred = np.arctan2(dy, dx) - poses[:, 2:3]
    return np.max(np.abs(np.asarray(wrap(alpha - pred))), axis=1)


def _residual_one(pose: Sequence[float], alpha: Sequence[float], pts: Points) -> float:
    """:func:`_residual` for one pose, in floats; NaN propagates, as in np.max."""
    x, y, psi = pose
    worst = 0.0
    for (bx, by), a in zip(pts, alpha, strict=True):
        r = abs(wrap(a - (math.atan2(by - y, bx - x) - psi)))
        if r > worst or math.isnan(r):
            worst = r
    return worst


def _finish(xy: np.ndarray, alpha: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heading, quality and NaN gating of the vector path (:func:`_resect_one` for one pose).

    quality is L/g at the solved position (:func:`quality`), and 0 where an input bearing is
    NaN or the solved pose does not reproduce the measured bearings to :data:`RESIDUAL_MAX`
    (three bearings fix three unknowns, so an exact solution always reproduces them; on the
    circle the solver's 0/0 can land anywhere, even where L/g is large).
    """
    finite_in = np.all(np.isfinite(alpha), axis=1)
    ok = np.all(np.isfinite(xy), axis=1) & finite_in
    xy = np.where(ok[:, None], xy, 0.0)
    alpha = np.where(finite_in[:, None], alpha, 0.0)
    psi = _heading(xy, alpha, b)
    poses = np.column_stack([xy, psi])
    ok &= _residual(poses, alpha, b) <= RESIDUAL_MAX
    near = (AT_BEACON * beacon_spacing(b)) ** 2
    ok &= np.min(np.sum((xy[:, None, :] - b[None, :, :]) ** 2, axis=2), axis=1) >= near
    q = np.where(ok, _quality(xy, b), 0.0)
    poses[q < QUALITY_MIN] = np.nan
    return poses, q


def resect(bearings: np.ndarray, beacons: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """General three-beacon resection (ToTal) for any layout → (poses (N, 3), quality (N,)).

    ``bearings`` (N, 3) (or (3,) → (3,) pose and a 0-d quality) as :func:`bearings` gives them,
    in the order of ``beacons`` (3, 2); only their differences fix the position, so any common
    heading offset is allowed. The position is ToTal's (:func:`_total_position`; for N poses
    mostly its homogeneous form, :class:`_ChunkLayout`); the heading ψ = atan2(beacon −
    position) − bearing, averaged over the three beacons (:func:`_heading`; for a pose that
    reproduces its bearings every beacon gives the same ψ, and the chunked path takes beacon
    B's), wrapped to (−π, π]; poses are [x, y, ψ] in the beacons' frame.

    ``quality`` (:func:`quality`) ≥ 0, larger is better: ≈ beacon spacing / (position error per
    radian of bearing noise). Poses are NaN where quality < :data:`QUALITY_MIN` (on or very near
    the circle through the beacons — for collinear beacons the line through them — or
    extremely far away), at a beacon (:data:`AT_BEACON`) and where any bearing is NaN (quality
    0): never a confident wrong answer.

    Accuracy: noise-free, the pose is exact to rounding (≲ 1e-12 relative off the circle).
    With bearing noise σ the position error is ≈ σ·L/quality; far from the beacons that is
    ≈ σ·r²/L, so the error relative to the distance r grows like σ·(r/L) and the absolute error
    like σ·L·(r/L)² — accuracy falls with the square of distance over beacon spacing
    (measured for the default layout: quality ≈ 0.38 (L/r)²). Collinear beacons are worse far
    away: quality ∝ sin θ·(L/r)³, θ the angle from their line.
    """
    alpha, single = as_rows(bearings, "positioning.resect", "bearings")
    b = check_beacons(beacons, "positioning.resect")
    if single:
        return _resect_one(alpha[0].tolist(), b.tolist())
    return _resect_many(alpha, b)


def _resect_careful(alpha: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`resect` for bearings (N, 3) by the reordered ToTal (:func:`_total_position`) and the
    explicit gates of :func:`_finish` → (poses (N, 3), quality (N,)): the scalar path's arithmetic,
    for the poses the chunked form leaves (:func:`_resect_many`)."""
    with np.errstate(invalid="ignore"):
        xy = _total_position(np.where(np.isfinite(alpha), alpha, 0.0), b)
    return _finish(xy, alpha, b)


def _resect_many(alpha: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`resect` for bearings (N, 3) → (poses (N, 3), quality (N,)).

    Chunks of :data:`_CHUNK` poses go through :func:`_resect_chunk`; the poses it does not accept
    are solved again, all together, by :func:`_resect_careful`. The poses are computed as the
    rows x, y, ψ of a (3, N) array, so every pass of the chunk writes contiguous memory; the
    (N, 3) result is its transpose (a Fortran-ordered view, the same values and shape).
    """
    n = alpha.shape[0]
    layout = _ChunkLayout.of(b)
    rows, q = np.empty((3, n)), np.empty(n)
    work = _ChunkWork(max(1, min(_CHUNK, n)))
    careful: list[np.ndarray] = []
    with np.errstate(all="ignore"):  # NaN/inf bearings and the circle: rejected, solved again
        for start in range(0, n, _CHUNK):
            stop = min(start + _CHUNK, n)
            ok = _resect_chunk(alpha[start:stop], layout, work.head(stop - start),
                               rows[:, start:stop], q[start:stop])
            if not ok.all():
                careful.append(start + np.flatnonzero(~ok.all(axis=0)))
    poses = rows.T
    if careful:
        idx = np.concatenate(careful)
        poses[idx], q[idx] = _resect_careful(alpha[idx], b)
    return poses, q


class _ChunkLayout:
    """The constants of :func:`_resect_chunk` for one beacon layout (A, B, C) = beacons 0, 1, 2.

    With B as origin, P_A = A − B and P_C = C − B as complex numbers, and unit phasors
    e_a = exp(i δ_a), e_b = exp(i δ_b) of the angles δ_a = β_B − β_A, δ_b = β_C − β_B that the
    pairs A–B and B–C subtend (β the bearings), the robot's position P is

        w = sin δ_b · conj(P_A e_a) + sin δ_a · conj(P_C) e_b,
        g = Im(P_A conj(P_C) e_a e_b),            P = B + g · conj(w) / |w|².

    This is ToTal's construction — P is where the circles through A, B and through B, C (the
    inscribed-angle circles of δ_a and δ_b) meet again: on their radical axis, a line through B,
    and on the first circle — with each cotangent written as cos δ / sin δ and the denominators
    cleared. Nothing is infinite, so no pose needs ToTal's cyclic reordering; |w| = 0 exactly
    on the circle through the three beacons (ToTal's D = 0).

    The phasors are used unnormalised: with t = tan(δ/2), e = (1 + i t)² / n, n = 1 + t², and
    the chunk works with (1 + i t)² = (1 − t²) + 2 i t, which needs no division. w, g and the
    other per-pose quantities are then N = n_a·n_b times their values above, and linear in the
    products of one of (1 − t_a², t_a) with one of (1 − t_b², t_b) (the factors 2 of 2 i t are
    in the coefficients). The gate rows f_AB, f_BC, which depend on one phasor only, are
    multiplied by the other phasor's n = 1 + t², so that they too carry the factor N. Written
    out, all of them and N itself are linear in the nine monomials of :data:`_FEATURES`, so one
    (8, 9) matrix product gives them all (:attr:`coef`, rows in :data:`_ROWS`; derived in the
    basis of those products, :data:`_PRODUCTS`; its eighth row is zeros: OpenBLAS multiplies
    eight rows by 8192 columns in 4–6 ns a column here, seven in 10–12). The common factor N
    cancels from the position and from Σ (:func:`_resect_chunk`); |w| alone is divided by it.
    """

    __slots__ = ("coef", "sigma0", "limits", "origin")

    def __init__(
        self, coef: np.ndarray, sigma0: float, limits: np.ndarray, origin: np.ndarray
    ) -> None:
        self.coef = coef  # (8, 9): _FEATURES → the rows of _ROWS, and a row of zeros
        self.sigma0 = sigma0  # Σ/L² at P = B (see _ROWS)
        self.limits = limits  # (3, 1): lower limits of |w|², X_AB, X_BC (see _resect_chunk)
        self.origin = origin  # (2, 1): beacon B

    @classmethod
    def of(cls, b: np.ndarray) -> _ChunkLayout:
        """The constants for a validated layout b (3, 2)."""
        (ax, ay), (bx, by), (cx, cy) = b.tolist()
        x0, y0, x2, y2 = ax - bx, ay - by, cx - bx, cy - by  # P_A, P_C
        kre, kim = x0 * x2 + y0 * y2, y0 * x2 - x0 * y2  # K = P_A conj(P_C)
        d_ab, d_bc, d_ca = pair_d2(b.tolist())  # |AB|², |BC|², |CA|²
        l2 = (d_ab + d_bc + d_ca) / 3.0  # L² (beacon_spacing)
        # In unit phasors (cos δ, sin δ) and their products u = ca·cb, p = ca·sb, q = sa·cb,
        # r = sa·sb: Re w = x0 p + x2 q + (y2 − y0) r, Im w likewise, g = kre (p + q) + kim (u − r).
        # (1 − t², t) are (cos δ, sin δ)·n / (1, 2): products u, p, q, r are their products
        # times (1, 2, 2, 4) / N. Columns (the basis of _PRODUCTS): c_a, t_a, c_b, t_b, c_a c_b,
        # c_a t_b, t_a c_b, t_a t_b, with c = 1 − t².
        wr = np.array([0, 0, 0, 0, 0, 2 * x0, 2 * x2, 4 * (y2 - y0)])
        wi = np.array([0, 0, 0, 0, 0, -2 * y0, -2 * y2, 4 * (x2 - x0)])
        g = np.array([0, 0, 0, 0, kim, 2 * kre, 2 * kre, -4 * kim])
        # Σ = |BC|²|PA|² + |CA|²|PB|² + |AB|²|PC|² = c + λ m with λ = g/|w|² (P − B = λ conj w):
        # |P_i − λ conj w|² = |P_i|² − 2λ Re(P_i w) + λ g, so m = (Σ weights) g − 2 Re(Q w)
        qre, qim = d_bc * x0 + d_ab * x2, d_bc * y0 + d_ab * y2  # Q = |BC|² P_A + |AB|² P_C
        m = (d_ab + d_bc + d_ca) * g - 2.0 * (qre * wr - qim * wi)
        # X_AB = (PA · conj PB) e_a = λ f_ab, X_BC = (PB · conj PC) e_b = λ f_bc (both real), with
        # f_ab = kim cb + (kre − |AB|²) sb and f_bc = kim ca + (kre − |BC|²) sa; times N:
        # N f_ab = (1 + t_a²)(kim c_b + 2 (kre − |AB|²) t_b), N f_bc likewise with a, b swapped,
        # and 1 + t² = 2 − c
        ab, bc = kre - d_ab, kre - d_bc
        f_ab = np.array([0, 0, 2 * kim, 4 * ab, -kim, -2 * ab, 0, 0])
        f_bc = np.array([2 * kim, 4 * bc, 0, 0, -kim, 0, -2 * bc, 0])
        # rows with μ = −λ: B − P = μ conj w, Σ/L² = sigma0 + μ·row, X = μ·row
        rows = np.array([wr, -wi, -g, -m / l2, -f_ab, -f_bc], dtype=float) @ _PRODUCTS
        coef = np.vstack([rows, _N_ROW, np.zeros(len(_FEATURES))])
        sigma0 = (d_bc * d_ab + d_ab * d_bc) / l2  # c/L² = (|BC|²|PA|² + |AB|²|PC|²)/L² at B
        near = (BEACON_MARGIN**2) * l2
        limits = np.array([[l2 / GAIN_MAX**2], [near], [near]])
        return cls(coef, sigma0, limits, np.array([[bx], [by]]))


_ROWS = ("Re w", "−Im w", "−g", "−m/L²", "−f_AB", "−f_BC", "N")
"""The rows of :attr:`_ChunkLayout.coef` (see :class:`_ChunkLayout`), each but N times N."""

_FEATURES = ("1", "t_a", "t_b", "t_a²", "t_b²", "t_a t_b", "t_a² t_b", "t_a t_b²", "t_a² t_b²")
"""The chunk's features (columns of :attr:`_ChunkLayout.coef`): monomials of the half-angle
tangents t = tan(δ/2) of the pairs A–B (a) and B–C (b)."""

_PRODUCTS = np.array([
    [1, 0, 0, -1, 0, 0, 0, 0, 0],  # c_a = 1 − t_a²
    [0, 1, 0, 0, 0, 0, 0, 0, 0],  # t_a
    [1, 0, 0, 0, -1, 0, 0, 0, 0],  # c_b = 1 − t_b²
    [0, 0, 1, 0, 0, 0, 0, 0, 0],  # t_b
    [1, 0, 0, -1, -1, 0, 0, 0, 1],  # c_a c_b
    [0, 0, 1, 0, 0, 0, -1, 0, 0],  # c_a t_b
    [0, 1, 0, 0, 0, 0, 0, -1, 0],  # t_a c_b
    [0, 0, 0, 0, 0, 1, 0, 0, 0],  # t_a t_b
], dtype=float)
"""(8, 9): the products in which :meth:`_ChunkLayout.of` derives its rows, in :data:`_FEATURES`."""

_N_ROW = np.array([1, 0, 0, 1, 1, 0, 0, 0, 1], dtype=float)
"""N = (1 + t_a²)(1 + t_b²) in :data:`_FEATURES`."""

_HALF_DIFF = np.array([[-0.5, 0.5, 0.0], [0.0, -0.5, 0.5]])
"""(2, 3): bearings (β_A, β_B, β_C) → half angles (δ_a/2, δ_b/2) of the pairs A–B, B–C."""


class _ChunkWork:
    """Work rows of :func:`_resect_chunk` for up to c poses: one (19, c) block, views by name.

    Rows are reused once their first content is dead: the half angles are not needed after the
    tangents, nor the features after the matrix product, so their rows then hold B − P, the
    gates, μ, the heading's scratch and Σ. The features' first row, the constant 1, is written
    here once and never again."""

    __slots__ = ("block", "half", "feat", "lin", "tmp", "gate", "mu", "psi", "k", "sig", "ok")

    def __init__(
        self, c: int, block: np.ndarray | None = None, ok: np.ndarray | None = None
    ) -> None:
        self.block = blk = np.empty((19, c)) if block is None else block
        self.half = blk[0:2]  # δ/2
        self.feat = blk[2:11]  # the 9 features (_FEATURES)
        blk[2] = 1.0
        self.lin = blk[11:19]  # coef @ feat, rows of _ROWS (and the padding's zeros)
        self.tmp = blk[0:2]  # (after the tangents) |w| parts, then B − P
        self.gate = blk[3:6]  # (after the product) |w|², X_AB, X_BC
        self.mu = blk[6]  # μ = −g/|w|² (of the scaled rows: μ/N)
        self.psi, self.k, self.sig = blk[7], blk[8], blk[9]  # heading, its turns; Σ/L²
        self.ok = np.empty((3, c), dtype=bool) if ok is None else ok

    def head(self, m: int) -> _ChunkWork:
        """The same rows for the first m poses (m ≤ c)."""
        if m == self.mu.shape[0]:
            return self
        return _ChunkWork(m, self.block[:, :m], self.ok[:, :m])


def _resect_chunk(alpha: np.ndarray, lay: _ChunkLayout, work: _ChunkWork, rows: np.ndarray,
                  q: np.ndarray) -> np.ndarray:
    """Solve bearings alpha (m, 3) into pose rows (3, m) (x, y, ψ) and q (m,) in place;
    → the gates (3, m) bool: a pose is accepted where its column is all true (the caller
    tests the whole block first: mostly every pose is).

    Position: :class:`_ChunkLayout`'s homogeneous ToTal from the half-angle tangents (two tan
    per pose). Heading: ψ = direction of B − P minus β_B, wrapped to (−π, π]; B − P = μ conj(w)
    comes straight from w, so its direction is exact to rounding however near P is to B; for a
    pose that reproduces all three bearings it is :func:`_heading`'s average to rounding.
    Quality: L·|w|/√Σ with Σ = |BC|²|PA|² + |CA|²|PB|² + |AB|²|PC|², which is L/g of
    :func:`quality` at P for any pose that reproduces its bearings (g: :func:`position_gain`).

    Accepted (everything else in the column is then final) iff all three hold:

    * |w|² ≥ L²/GAIN_MAX²: well conditioned (:data:`GAIN_MAX`) — not near the circle, not far;
    * X_AB = (A − P)·conj(B − P)·e_a ≥ (BEACON_MARGIN·L)² and likewise X_BC for B, C. Both are
      real by construction (P sits on both circles) and equal ±|PA||PB|, ±|PB||PC|: positive iff
      P sees A–B and B–C under the measured angles and not the measured ± π, which the circle
      equations cannot tell apart (bearings no pose reproduces: the residual gate's job), and
      the margin keeps P off the beacons (:data:`BEACON_MARGIN`).

    Rejected rows hold garbage; the caller solves them by :func:`_resect_careful`. Together
    these gates accept only poses the explicit gates of :func:`_finish` pass: residual ≲ 1e-12
    rad ≪ :data:`RESIDUAL_MAX`, quality ≳ 1e-4 ≫ :data:`QUALITY_MIN`. NaN bearings fail them.
    """
    half, feat, lin, tmp, gate, mu = work.half, work.feat, work.lin, work.tmp, work.gate, work.mu
    np.matmul(_HALF_DIFF, alpha.T, out=half)
    # features (_FEATURES): t = tan(δ/2) (rows a, b), t², then the products
    t, t2 = feat[1:3], feat[3:5]
    np.tan(half, out=t)
    np.square(t, out=t2)
    np.multiply(t[0], t[1], out=feat[5])
    np.multiply(t2, t[::-1], out=feat[6:8])  # t_a² t_b, t_b² t_a
    np.square(feat[5], out=feat[8])  # t_a² t_b²
    np.matmul(lay.coef, feat, out=lin)
    n2, w2 = lin[6], gate[0]
    n2 *= n2  # N², the scale of |w|² in the rows
    # position: B − P = μ conj(w), μ = −g/|w|² (the factor N cancels)
    np.square(lin[0:2], out=tmp)
    np.add(tmp[0], tmp[1], out=w2)
    np.divide(lin[2], w2, out=mu)
    w2 /= n2  # |w|² of the unit phasors
    np.multiply(lin[0:2], mu, out=tmp)
    np.subtract(lay.origin, tmp, out=rows[0:2])
    # heading: atan2(B − P) − β_B, wrapped by ψ − 2π·ceil(ψ/2π − 1/2) into (−π, π]. The
    # direction is arctan(dy/dx), plus π where dx has its sign bit set (−0.0 too): the same
    # angle modulo 2π, which the wrap removes, and one libm arctan (≈ 9 ns a value here)
    # instead of arctan2 (≈ 22 ns). dx = 0 gives ±inf → ±π/2; dx = dy = 0 (P = B) fails the gates.
    psi, k, west = work.psi, work.k, work.ok[0]
    np.divide(tmp[1], tmp[0], out=psi)
    np.arctan(psi, out=psi)
    np.signbit(tmp[0], out=west)
    np.multiply(west, math.pi, out=k)
    psi += k
    psi -= alpha[:, 1]
    np.multiply(psi, 1.0 / TAU, out=k)
    k -= 0.5
    np.ceil(k, out=k)
    k *= TAU
    head = rows[2]
    np.subtract(psi, k, out=head)
    # within rounding of an odd multiple of π the wrap can give −π or π plus an ulp: both → π
    np.minimum(head, math.pi, out=head)
    np.less_equal(head, -math.pi, out=west)
    np.copyto(head, math.pi, where=west)
    # quality: √(|w|² / (Σ/L²)), Σ/L² = sigma0 + μ·row (the factor N cancels)
    sig = work.sig
    np.multiply(mu, lin[3], out=sig)
    sig += lay.sigma0
    np.divide(w2, sig, out=sig)
    np.sqrt(sig, out=q)
    # gates: |w|², X_AB, X_BC against their limits
    np.multiply(lin[4:6], mu, out=gate[1:3])
    ok = work.ok
    np.greater_equal(gate, lay.limits, out=ok)
    return ok


def _resect_one(alpha: Sequence[float], pts: Points) -> tuple[np.ndarray, np.float64]:
    """:func:`resect` for one bearing triple, in floats: the same solver and the same gates as
    :func:`_finish` — quality 0 for a NaN bearing, a non-finite position or a residual above
    :data:`RESIDUAL_MAX`; the pose NaN where quality < :data:`QUALITY_MIN`."""
    xy = _total_position_one(alpha, pts) if all(map(math.isfinite, alpha)) else None
    if xy is None:
        return np.full(3, np.nan), np.float64(0.0)
    pose = [*xy, _heading_one(*xy, alpha, pts)]
    near = (AT_BEACON * _spacing(pts)) ** 2
    at_beacon = min((xy[0] - bx) ** 2 + (xy[1] - by) ** 2 for bx, by in pts) < near
    q = (_quality_one(*xy, pts) if not at_beacon
         and _residual_one(pose, alpha, pts) <= RESIDUAL_MAX else 0.0)
    if q < QUALITY_MIN:
        pose = [math.nan] * 3
    return np.array(pose), np.float64(q)


# ---------------------------------------------------------------------------------------------
# the paper's closed form, eqs 20–27


def paper_layout(beacons: np.ndarray) -> dict[str, float]:
    """The constants of eqs 20–26 for beacons (A, B, C) in the paper's layout (Fig. 2).

    Returns h (y of B; eq. 20 has B at (0, h)), φ (direction of the line C → B from the x axis),
    a = |AB|, b = |CB|, ζ3 (exterior angle at B). ValueError if B is not on the y axis.

    ζ3 is taken signed, ζ3 = wrap(φ − direction(B → A)): for the ordering of Fig. 2 (A, B, C
    clockwise, as our default layout) it is the exterior angle π − ∠ABC ∈ (0, π); for the
    mirrored ordering it is −(π − ∠ABC), for collinear beacons 0; eqs 23–26 hold for all three.
    """
    bc = check_beacons(beacons, "positioning.paper_layout")
    pa, pb, pc = bc
    if abs(pb[0]) > PAPER_B_X_TOL * beacon_spacing(bc):
        raise ValueError(
            "positioning.paper_layout: eqs 20-21 need beacon B at (0, h); got B at "
            f"({pb[0]:g}, {pb[1]:g}) — translate the frame or use resect()"
        )
    phi = float(np.arctan2(pb[1] - pc[1], pb[0] - pc[0]))
    zeta3 = float(wrap(phi - np.arctan2(pa[1] - pb[1], pa[0] - pb[0])))
    return {
        "h": float(pb[1]),
        "phi": phi,
        "a": float(np.hypot(*(pa - pb))),
        "b": float(np.hypot(*(pc - pb))),
        "zeta3": zeta3,
    }


def paper_angles(bearings: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(α, β, γ) of §5 from bearings (N, 3) of (A, B, C), each (N,).

    Derived from eqs 22–24: eq. 22 (θr = φ + ζ1 − γ, with φ + ζ1 the direction from the robot to
    B) makes γ the bearing of B; the law of sines in OAB (eq. 23) and OCB (eq. 24) makes α the
    angle from A to B and β the angle from B to C as seen from the robot O, CCW positive:
    α = wrap(γ_B − γ_A), β = wrap(γ_C − γ_B), γ = bearing of B.
    """
    br = np.asarray(bearings, dtype=float).reshape(-1, 3)
    alpha = np.asarray(wrap(br[:, 1] - br[:, 0]))
    beta = np.asarray(wrap(br[:, 2] - br[:, 1]))
    return alpha, beta, br[:, 1].copy()


def resect_paper(bearings: np.ndarray, beacons: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's closed form, eqs 20–26 → (poses (N, 3) [x, y, ψ], quality (N,)) like resect.

    Layout (Fig. 2, :func:`paper_layout`): beacons (A, B, C), B at (0, h); φ the direction of the
    line C → B; a = |AB|, b = |CB|; ζ3 the exterior angle at B (signed, see paper_layout).
    ValueError for a layout with B off the y axis (the general :func:`resect` covers any).
    Angles (:func:`paper_angles`): α = β_B − β_A, β = β_C − β_B, γ = β_B.

    ζ1 = tan⁻¹(num/den) (eq. 25) fixes ζ1 only modulo π; d = b·sin(β + ζ1)/sin β (eq. 26) is
    then signed, and since d is a distance we take the branch with d ≥ 0 (ζ1 += π where the
    first gives d < 0). With that, eqs 20–22 give x_r, y_r and θr (= our ψ, wrapped) in the
    whole plane. Unusable (NaN) where resect's quality gate says so, where |sin β| <
    :data:`SIN_BETA_MIN` (robot on the line BC: eq. 26 is 0/0) and for NaN bearings.

    What differs from the paper: nothing in eqs 20–26 but the branch choice above and the signed
    ζ3; the pose is returned as [x, y, ψ] in the target frame, not the paper's eq. 27 polar
    quantities (see :func:`paper_eq27`, whose θ1 differs from DESIGN §2's).
    """
    alpha_all, single = as_rows(bearings, "positioning.resect_paper", "bearings")
    b = check_beacons(beacons, "positioning.resect_paper")
    lay = paper_layout(b)
    h, phi, a, bb, zeta3 = lay["h"], lay["phi"], lay["a"], lay["b"], lay["zeta3"]
    finite_in = np.all(np.isfinite(alpha_all), axis=1)
    alpha, beta, gamma = paper_angles(np.where(finite_in[:, None], alpha_all, 0.0))
    sa, sb = np.sin(alpha), np.sin(beta)
    num = bb * sa * sb - a * sb * np.sin(zeta3 - alpha)  # eq. 25
    den = a * sb * np.cos(zeta3 - alpha) - bb * sa * np.cos(beta)
    with np.errstate(divide="ignore", invalid="ignore"):
        zeta1 = np.arctan(num / den)  # eq. 25 (modulo π)
        d = bb * np.sin(beta + zeta1) / sb  # eq. 26
    zeta1 = np.where(d < 0, zeta1 + np.pi, zeta1)
    d = np.abs(d)
    x_r = -d * np.cos(phi + zeta1)  # eq. 20
    y_r = h - d * np.sin(phi + zeta1)  # eq. 21
    theta_r = np.asarray(wrap(phi + zeta1 - gamma))  # eq. 22
    poses = np.column_stack([x_r, y_r, theta_r])
    ok = finite_in & (np.abs(sb) >= SIN_BETA_MIN) & np.all(np.isfinite(poses), axis=1)
    poses = np.where(ok[:, None], poses, 0.0)
    ok &= _residual(poses, np.where(finite_in[:, None], alpha_all, 0.0), b) <= RESIDUAL_MAX
    q = np.where(ok, _quality(poses[:, :2], b), 0.0)
    poses[q < QUALITY_MIN] = np.nan
    if single:
        return poses[0], q[0]
    return poses, q


def paper_eq27(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 27 as printed: e = √(x_r² + y_r²), θ1 = tan⁻¹(y_r/x_r), θ2 = θ1 − θr; poses (N, 3).

    Not the project's polar state: DESIGN §2 (under whose signs eqs 5–8 follow from 1–4) uses
    θ1 = atan2(−y, −x), the direction from the robot to the target. The two agree for x_r < 0
    (robot behind the target, the paper's Figs 3–6 starts) and differ by ±π for x_r > 0, where
    eq. 27's one-argument tan⁻¹ folds the robot onto the wrong side. Use
    kinematics.to_polar for the controller; this helper exists to compare with the paper.
    """
    p = np.asarray(poses, dtype=float).reshape(-1, 3)
    x_r, y_r, theta_r = p[:, 0], p[:, 1], p[:, 2]
    e = np.hypot(x_r, y_r)
    with np.errstate(divide="ignore", invalid="ignore"):
        theta1 = np.arctan(y_r / x_r)
    return e, theta1, theta1 - theta_r
