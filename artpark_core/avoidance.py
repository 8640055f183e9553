"""Collision avoidance: a control-barrier-function safety filter on a module's command.

Every moving module passes its controller's nominal command u = (v, ω) through
:class:`Avoider` before the plant. The filter changes u as little as possible (least squares in
units of the limits) subject to one linear constraint per pair of covering circles, and never
leaves the limits.

**Cover.** Each body rectangle (:func:`~artpark_core.kinematics.body_boxes_local`) is covered by
its circumscribed circle: centre the rectangle's centre, radius half its diagonal
(:func:`cover`). The front circle's centre sits ``a_f`` ahead of P along ψ, the rear one ``a_r``
ahead of R along ψr = ψ − φ, so for a module's state q = [x, y, ψ, φ]

    c_f = P + a_f·e(ψ),        c_r = P − l1·e(ψ) − (l2 − a_r)·e(ψr),

and, with ψ̇ from eq. 3 and ψ̇r = ψ̇ − ω, their velocities are linear in u:
ċ = J(q)·u (:func:`cover_jacobians`, checked against finite differences of eqs 1–4 in the
tests).

**Barrier.** For one of own circles (centre c, radius r) and one of a neighbour's (c', r'):
h = |c − c'| − r − r' − margin ≥ 0 means the covers, grown by ``margin``, do not meet. The
filter asks ḣ ≥ −γ·h of its own motion alone, n·J u ≥ −γ h with n = (c − c')/|c − c'|, as if
the neighbour stood still. When both modules of a pair filter this way, ḣ ≥ −2γh, so h stays
positive all the same (it can only decay exponentially); u = 0 always satisfies a constraint
with h ≥ 0, so the filter is never infeasible while the covers are apart. ``margin`` absorbs
what the continuous-time argument leaves out: the command is held for a control period, the
neighbours' poses are a step old and noisy (:data:`DEFAULT_MARGIN`).

**Deadlock.** Two modules facing each other, each pushed forward by its controller, both stop
at the margin. A module that has been held back (:attr:`Avoider.blocked_for`) for
``stuck_time`` by a neighbour of higher or equal priority (the coordinator's ranks, lower
first) — or for twice that by any other, e.g. one standing in its way — backs off: for
``backoff_time`` its nominal command is straight away from that neighbour at half speed
(reverse if it is ahead, forward if behind), then for as long back the way it was going at
half speed with the body angle steered to 0.8 φ_max so that it passes beside the neighbour,
both still filtered; then its controller takes over again from the new pose, beside the line the
two were on. A module standing still at its staging pose makes way likewise when a module of
higher priority has pressed against it (:meth:`Avoider.crowded`), then returns.

Pure numpy, no I/O. Shapes: states (4,) or (K, 4) [x, y, ψ, φ]; u (2,) [v, ω].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import ClassVar

import numpy as np

from artpark_core.kinematics import body_boxes_local
from artpark_core.robot import _SCHEMA, ParamError, RobotParams, _finite

DEFAULT_MARGIN = 0.05
"""[m] clearance kept between covering circles: with v_max = 0.3 m/s and a 0.05 s period a
module moves 1.5 cm a step, and a neighbour's pose is a step old and noisy."""
DEFAULT_GAMMA = 2.0
"""[1/s] barrier rate γ: the clearance may shrink at most at γ·h (γ·period = 0.1 per step)."""
ACTIVE_RANGE = 1.0
"""[m] neighbours' circles farther than this beyond the margin give no constraint (they
cannot be reached within a few steps at any speed the limits allow)."""
FEASIBLE_TOL = 1e-9
"""Slack in the constraint test of a candidate command."""


@lru_cache(maxsize=64)
def cover(params: RobotParams) -> tuple[float, float, float]:
    """(a_f, a_r, radius): the covering circles' offsets along the front heading from P and
    along the rear heading from R [m], and the larger of their radii [m] — computed once per
    geometry (the filter asks for it several times a step)."""
    front, rear = body_boxes_local(params)
    a_f = float(front[:, 0].mean())
    a_r = float(rear[:, 0].mean())
    radius = max(float(np.hypot(*(front.max(0) - front.min(0)))),
                 float(np.hypot(*(rear.max(0) - rear.min(0))))) / 2
    return a_f, a_r, radius


@lru_cache(maxsize=64)
def reach(params: RobotParams) -> float:
    """How far [m] from P any point of either covering circle can lie: the farther circle
    centre (the front one ``a_f`` ahead of P; the rear one at most ``l1`` + |``l2`` − ``a_r``|
    away, whatever the joint) plus the radius."""
    a_f, a_r, radius = cover(params)
    return max(abs(a_f), params.l1 + abs(params.l2 - a_r)) + radius


def _no_rows() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`barrier_constraints` without a row."""
    return np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=int)


def cover_centres(q: np.ndarray, params: RobotParams) -> np.ndarray:
    """Centres of the front and rear covering circles: (…, 2, 2) — body, xy — for q (…, 4)."""
    q = np.asarray(q, dtype=float)
    a_f, a_r, _ = cover(params)
    x, y, psi, psr = q[..., 0], q[..., 1], q[..., 2], q[..., 2] - q[..., 3]
    c, s, cr, sr = np.cos(psi), np.sin(psi), np.cos(psr), np.sin(psr)
    k = params.l2 - a_r
    out = np.empty(q.shape[:-1] + (2, 2))
    out[..., 0, 0], out[..., 0, 1] = x + a_f * c, y + a_f * s  # front
    out[..., 1, 0] = x - params.l1 * c - k * cr  # rear
    out[..., 1, 1] = y - params.l1 * s - k * sr
    return out


def cover_jacobians(q: np.ndarray, params: RobotParams) -> np.ndarray:
    """∂ċ/∂u of both circle centres for one state q (4,): (2, 2, 2) — body, xy, (v, ω).

    ψ̇ = (v sin φ + l2 ω)/D (eq. 3, D = l2 + l1 cos φ) and ψ̇r = ψ̇ − ω; ė(θ) = θ̇·e⊥(θ).
    In plain floats: it is computed for one state at every step."""
    _, _, psi, phi = (float(c) for c in q)
    a_f, a_r, _ = cover(params)
    l1, k = params.l1, params.l2 - a_r
    d = params.l2 + l1 * math.cos(phi)
    pv, pw = math.sin(phi) / d, params.l2 / d  # ψ̇ = pv·v + pw·ω; ψ̇r = pv·v + (pw − 1)·ω
    c, s = math.cos(psi), math.sin(psi)
    cr, sr = math.cos(psi - phi), math.sin(psi - phi)
    # front: ċf = e·v + a_f·n·ψ̇; rear: ċr = e·v − l1·n·ψ̇ − k·nr·ψ̇r, with e = (c, s),
    # n = (−s, c), nr = (−sr, cr)
    return np.array([
        [[c - a_f * s * pv, -a_f * s * pw],
         [s + a_f * c * pv, a_f * c * pw]],
        [[c + (l1 * s + k * sr) * pv, l1 * s * pw + k * sr * (pw - 1.0)],
         [s - (l1 * c + k * cr) * pv, -l1 * c * pw - k * cr * (pw - 1.0)]],
    ])


def barrier_constraints(q: np.ndarray, params: RobotParams, others: np.ndarray,
                        others_params: Sequence[RobotParams], margin: float = DEFAULT_MARGIN,
                        gamma: float = DEFAULT_GAMMA, active_range: float = ACTIVE_RANGE,
                        partner: int | None = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The barrier constraints A u ≥ b of own state q (4,) against neighbours (K, 4).

    Returns (A (M, 2), b (M,), h (M,) the clearances, owner (M,) the neighbour index of each
    row); only circle pairs with h < ``active_range`` give a row. ``partner``: the index of the
    leader being docked to, whose rear circle own front circle may meet (the coupling: the one
    allowed contact); its other circle pairs still count.

    Neighbours whose P is too far for any of their circles to come within ``active_range``
    of one of its own (:func:`reach`) are left out first: the same rows, the work only for
    those near."""
    others = np.asarray(others, dtype=float).reshape(-1, 4)
    if len(others) == 0:
        return _no_rows()
    uniform = all(p is params or p == params for p in others_params)
    own = reach(params)
    theirs = own if uniform else np.array([reach(p) for p in others_params])
    bound = (own + theirs + margin + active_range) * (1 + 1e-9) + 1e-9
    near = np.hypot(others[:, 0] - q[0], others[:, 1] - q[1]) <= bound
    if not near.all():
        idx = np.flatnonzero(near)
        if len(idx) == 0:
            return _no_rows()
        at = {int(j): n for n, j in enumerate(idx)}
        a, b, h, owner = barrier_constraints(
            q, params, others[idx], [others_params[j] for j in idx], margin, gamma,
            active_range, None if partner is None else at.get(partner))
        return a, b, h, idx[owner]
    own_c = cover_centres(q, params)  # (2, 2)
    own_j = cover_jacobians(q, params)  # (2, 2, 2)
    r_own = cover(params)[2]
    if uniform:
        their = cover_centres(others, params)  # (K, 2, 2)
        radii = np.full(len(others), 2 * r_own)
    else:
        their = np.array([cover_centres(qk, pk) for qk, pk in
                          zip(others, others_params, strict=True)])
        radii = r_own + np.array([cover(pk)[2] for pk in others_params])
    diff = own_c[None, :, None, :] - their[:, None, :, :]  # (K, own body, their body, xy)
    dist = np.hypot(diff[..., 0], diff[..., 1])
    h = dist - radii[:, None, None] - margin
    sel = h < active_range
    if partner is not None:
        sel[partner, 0, 1] = False  # own front, the partner's rear
    k, i, _ = np.nonzero(sel)
    d_sel, h_sel = diff[sel], h[sel]
    nd = dist[sel]
    with np.errstate(invalid="ignore", divide="ignore"):
        nrm = np.where(nd[:, None] > 0, d_sel / nd[:, None], np.array([1.0, 0.0]))
    a = np.einsum("mx,mxu->mu", nrm, own_j[i])
    return a, -gamma * h_sel, h_sel, k


def solve_qp2(z_nom: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """argmin |z − z_nom|² subject to a z ≥ b, for z in the plane: a (M, 2), b (M,).

    Exact: the optimum is z_nom, its projection on one constraint's line, or the crossing of
    two lines; z_nom itself when it is feasible, else every candidate is tested and the
    cheapest feasible one wins. If none is feasible
    (the constraints contradict each other), the candidate of least worst violation. → (z, worst
    violation ≥ 0)."""
    z_nom = np.asarray(z_nom, dtype=float)
    m = len(a)
    if m == 0 or (nominal := float(np.max(b - a @ z_nom))) <= FEASIBLE_TOL:
        # the nominal command is feasible: it is the optimum (cost 0), nothing to search —
        # the common case, and the search is O(M²) candidates against M rows
        return z_nom.copy(), max(nominal, 0.0) if m else 0.0
    cands = [z_nom]
    norms = np.einsum("ij,ij->i", a, a)
    ok = norms > 0.0  # any row that constrains at all: a tiny one projects far, harmlessly
    if ok.any():
        with np.errstate(over="ignore", invalid="ignore"):  # a far projection: inf or NaN
            t = (b[ok] - a[ok] @ z_nom) / norms[ok]
            cands.extend(z_nom + t[:, None] * a[ok])
    if m >= 2:
        i, j = np.triu_indices(m, 1)
        det = a[i, 0] * a[j, 1] - a[i, 1] * a[j, 0]
        good = np.abs(det) > 1e-12
        i, j, det = i[good], j[good], det[good]
        zx = (b[i] * a[j, 1] - a[i, 1] * b[j]) / det
        zy = (a[i, 0] * b[j] - b[i] * a[j, 0]) / det
        cands.extend(np.column_stack([zx, zy]))
    cands.append(np.zeros(2))
    z = np.array(cands)
    z = z[np.isfinite(z).all(axis=1)]  # (a far projection, never chosen; z_nom and 0 stay)
    viol = np.max(np.maximum(b[None, :] - z @ a.T, 0.0), axis=1)
    cost = np.sum((z - z_nom) ** 2, axis=1)
    feasible = viol <= FEASIBLE_TOL
    if feasible.any():
        best = int(np.argmin(np.where(feasible, cost, np.inf)))
    else:
        best = int(np.lexsort((cost, viol))[0])
    return z[best], float(viol[best])


def box_redundant(a: np.ndarray, b: np.ndarray, bounded: np.ndarray) -> np.ndarray:
    """Which rows of a z ≥ b (a (M, 2), z in units of the limits) every z of the box
    |z_i| ≤ 1 satisfies — min over the box of a·z is −Σ|a_i| ≥ b — so that, with both axes
    bounded, the QP's feasible set and optimum are the same without them (M,) bool. Far
    neighbours give such rows (b = −γh, h up to :data:`ACTIVE_RANGE`); dropping them keeps
    :func:`solve_qp2`'s O(M²) search small."""
    if not np.all(bounded):
        return np.zeros(len(b), dtype=bool)
    return b <= -np.abs(a).sum(axis=1)


def box_rows(bounded: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The limits |z_i| ≤ 1 of the command in units of the limits (for the bounded axes of
    ``bounded`` (2,)) as rows a z ≥ b."""
    rows, rhs = [], []
    for axis in range(2):
        if bounded[axis]:
            e = np.zeros(2)
            e[axis] = 1.0
            rows.extend([e, -e])
            rhs.extend([-1.0, -1.0])
    return np.array(rows).reshape(-1, 2), np.array(rhs)


@dataclass(frozen=True)
class AvoidanceSettings:
    """Collision avoidance in every module (``avoidance`` in a swarm config): the safety
    filter's parameters and the neighbour sensing it relies on."""

    __pydantic_config__: ClassVar[dict[str, object]] = _SCHEMA

    enabled: bool = True
    """filter every moving module's command (false: drive blind, as before)"""
    range: float = 2.0
    """[m] a module senses the poses of the modules whose P is within this distance of its own
    (a stand-in for a range sensor or vehicle-to-vehicle messages: in the simulator the poses
    come from the modules' published states)"""
    sigma: float = 0.002
    """[m] std of the noise on every sensed position, own and neighbours' (headings: sigma /
    0.1 m rad)"""
    margin: float = DEFAULT_MARGIN
    """[m] clearance kept between covering circles"""
    gamma: float = DEFAULT_GAMMA
    """[1/s] barrier rate: the clearance may shrink at most at gamma x clearance"""
    stuck_time: float = 1.5
    """[s] held back this long by a module of higher priority (twice this by any other) -> back
    off"""
    backoff_time: float = 1.0
    """[s] each of the back-off's two parts (reverse, then swerve)"""

    def __post_init__(self) -> None:
        for name in ("range", "margin", "gamma", "stuck_time", "backoff_time"):
            _finite(name, getattr(self, name))
        _finite("sigma", self.sigma, positive=False)
        if self.sigma > 0.1:
            raise ParamError("sigma", f"must be at most 0.1 m, got {self.sigma}")


@dataclass
class Filtered:
    """One filtered command and why."""

    u: np.ndarray
    """(2,) the command for the plant"""
    active: bool
    """the filter changed the nominal command"""
    blocker: int | None
    """index of the neighbour whose constraint binds hardest (None: none binds)"""
    clearance: float
    """[m] smallest clearance h over the constraints (inf: no neighbour near)"""
    backing_off: bool
    armed: bool = False
    """a back-off from ``blocker`` was armed this step (it starts with the next command)"""


class Avoider:
    """The safety filter of one module, with its deadlock memory.

    ``command(q, u_nom, others, others_params, others_rank, partner)`` once per control period:
    own state q (4,) (its own estimate of it), nominal u (2,), neighbours' states (K, 4), their
    geometry and priority ranks (lower rank = higher priority; own rank ``rank``), and the
    index of the leader it docks to (its coupling is exempt, :func:`barrier_constraints`).
    """

    def __init__(self, params: RobotParams, period: float,
                 settings: AvoidanceSettings | None = None, rank: int = 0) -> None:
        self.params = params
        self.period = period
        self.settings = settings or AvoidanceSettings()
        self.rank = rank
        lim = params.limits
        self.scale = np.array([lim.v_max if lim.v_max is not None else 1.0,
                               lim.omega_max if lim.omega_max is not None else 1.0])
        self.bounded = np.array([lim.v_max is not None, lim.omega_max is not None])
        self.box = box_rows(self.bounded)
        """the limits as QP rows (:func:`box_rows`), made once: they do not change"""
        self.blocked_for = 0.0
        """[s] how long the nominal command has been held back by a higher-priority module"""
        self.backoff_left = 0.0
        """[s] of back-off still to drive"""
        self.backoff_turn = 0.0
        """sign of φ during the back-off's swerve"""
        self.backoff_dir = 1.0
        """+1: the blocker was ahead (back off in reverse), −1: behind (back off forward)"""
        self.backoff_straight = False
        """the back-off under way retreats straight for its whole length (no swerve)"""
        self.crowded_for = 0.0
        """[s] how long a higher-priority module has pressed against this standing one"""

    def _arm(self, q: np.ndarray, other: np.ndarray) -> None:
        """Arm a back-off from ``other``: first away from it along the own heading (reverse if
        it is ahead of P, forward if behind), then back toward the way it was going with the
        body angle set so that the travel direction turns away from ``other``'s side (eq. 3:
        ψ̇ = v·sin φ / D once ω has set φ, so the sign of φ is that of the wanted turn times
        the sign of v)."""
        psi = float(q[2])
        dx, dy = float(other[0] - q[0]), float(other[1] - q[1])
        ahead = math.cos(psi) * dx + math.sin(psi) * dy >= 0
        self.backoff_dir = 1.0 if ahead else -1.0
        # travel of the swerve: +e(ψ) if the blocker was ahead, −e(ψ) if behind
        left = self.backoff_dir * (math.cos(psi) * dy - math.sin(psi) * dx) > 0
        turn = -1.0 if left else 1.0  # clockwise away from a blocker on the left
        self.backoff_turn = turn * self.backoff_dir
        self.backoff_left = 2 * self.settings.backoff_time
        self.backoff_straight = False

    def retreat_straight(self) -> None:
        """Make the back-off just armed a straight retreat for both its parts (twice as far
        from the blocker, no swerve): for a module that will drive round the blocker on a
        path of its own afterwards (a detour, :mod:`artpark_core.detour`) and needs the room
        to turn, not a swerve to a side of the filter's choosing."""
        self.backoff_straight = True

    def crowded(self, q: np.ndarray, others: np.ndarray, others_params: Sequence[RobotParams],
                others_rank: Sequence[int]) -> bool:
        """For a module standing still (waiting at its staging pose): whether to make way. True
        once a module of higher priority has pressed against it — covers closer than the
        margin — for ``stuck_time``; the back-off is then armed (:meth:`command` drives it)."""
        s = self.settings
        _, _, h, owner = barrier_constraints(q, self.params, others, others_params, s.margin,
                                             s.gamma)
        close = [int(k) for k, hk in zip(owner, h, strict=True)
                 if hk < s.margin and others_rank[int(k)] < self.rank]
        if not close:
            self.crowded_for = max(0.0, self.crowded_for - self.period)
            return False
        self.crowded_for += self.period
        if self.crowded_for < s.stuck_time:
            return False
        self.crowded_for = 0.0
        self._arm(q, others[close[0]])
        return True

    def command(self, q: np.ndarray, u_nom: np.ndarray, others: np.ndarray,
                others_params: Sequence[RobotParams], others_rank: Sequence[int],
                partner: int | None = None) -> Filtered:
        s = self.settings
        u_nom = np.asarray(u_nom, dtype=float)
        backing = self.backoff_left > 0
        if backing:
            partner = None  # a back-off is no approach: the leader's rear body counts too
            # first half: straight back; second half: forward, steering away from the blocker
            reverse = self.backoff_left > s.backoff_time or self.backoff_straight
            self.backoff_left -= self.period
            v = 0.5 * self.scale[0] * self.backoff_dir
            if reverse:
                u_nom = np.array([-v, 0.0])
            else:
                phi_max = self.params.limits.phi_max or math.pi / 3
                phi_goal = 0.8 * phi_max * self.backoff_turn
                u_nom = np.array([v, 3.0 * (phi_goal - float(q[3]))])
        a, b, h, owner = barrier_constraints(q, self.params, others, others_params, s.margin,
                                             s.gamma, partner=partner)
        box_a, box_b = self.box
        phi_max = self.params.limits.phi_max
        if phi_max is not None and abs(float(q[3])) >= phi_max - 1e-6:
            # at the joint stop the plant ignores ω pushing further (eq. 3 then sees ω = 0):
            # keep the filter's model true by not pushing
            box_a = np.vstack([box_a, [0.0, -np.sign(float(q[3]))]])
            box_b = np.append(box_b, 0.0)
        a_s = a * self.scale[None, :]
        keep = ~box_redundant(a_s, b, self.bounded)
        a_z = np.vstack([a_s[keep], box_a])
        b_z = np.concatenate([b[keep], box_b])
        z_nom = u_nom / self.scale
        z, _ = solve_qp2(z_nom, a_z, b_z)
        u = z * self.scale
        active = bool(np.any(np.abs(u - u_nom) > 1e-9 * (1 + np.abs(u_nom))))
        blocker = None
        if len(a):
            slack = a @ u - b  # 0: binding
            k = int(np.argmin(slack + h))  # binding and close
            blocker = int(owner[k])
        # held back: the filter binds and leaves the module (almost) standing — whatever the
        # nominal speed, which a controller may itself have lowered near an obstacle
        held = active and not backing and abs(u[0]) < 0.2 * self.scale[0]
        if held and blocker is not None and blocker != partner:
            # a higher-priority blocker is yielded to at once, a lower-priority one only after
            # it had its own chance to yield first (twice the wait): a standing module, which
            # never yields, is driven around all the same
            self.blocked_for += self.period * (1.0 if others_rank[blocker] <= self.rank else 0.5)
        else:
            self.blocked_for = max(0.0, self.blocked_for - self.period)  # forgets slowly
        armed = self.blocked_for >= s.stuck_time and blocker is not None
        if armed:
            assert blocker is not None
            self.blocked_for = 0.0
            self._arm(q, others[blocker])
        return Filtered(u=u, active=active, blocker=blocker,
                        clearance=float(h.min()) if len(h) else float("inf"),
                        backing_off=backing, armed=armed)
