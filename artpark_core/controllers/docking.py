"""A docking controller that truly converges, straightens the body and drives near full speed.

Controller ``docking``. Why not the paper's law: DESIGN §3 measures that eqs 12–13 stall a few
mm short with the body folded; heading-rate inversion of an Aicardi-type polar law reaches the
pose but ends folded, because its path curvature does not go to zero at the target.

**Idea: control the path's curvature, let the body angle follow.** Choose the heading rate
Ω = ψ̇ = κ·v for a commanded path curvature κ and invert eq. 3 for the joint rate:

    ω = (D·Ω − v·sin φ)/l2 = v·(D·κ − sin φ)/l2,      D = l2 + l1·cos φ      (eqs 3, 4)

Then ψ follows κ exactly and the body angle obeys, per metre s driven forward,

    dφ/ds = (D·κ − sin φ)/l2,

a stable first-order lag (length ≈ l2) towards the angle sin φ = D·κ of a steady turn. So
φ → 0 wherever the path straightens while driving forward. Three consequences shape the law:

* **Speed only, never the path, is traded against the limits.** ω is linear in v for a given κ,
  so |ω| ≤ ω_max is met by lowering v (:func:`speed_for_joint_rate`): the closed-loop path in
  arc length is unchanged. |κ| ≤ κ_max with sin φ_lim = D(φ_lim)·κ_max keeps the steady body
  angle inside φ_lim < φ_max, and φ moves monotonically towards it (no overshoot of the stop).
* **The final segment is a straight line**: line-of-sight guidance to the docking line
  y = 0, ψ_d = −atan(y/Δ), κ = k_h·(ψ_d − ψ) (:func:`los_heading`, :func:`curvature_command`),
  with k_h = 4/Δ (critically damped in arc length: y'' + k_h·y' + (k_h/Δ)·y = 0). y, ψ and φ
  all decay with distance, so arriving along the line means arriving straight. The speed
  along the line falls only in the last ``x_slow`` = 3 cm (v ∝ remaining distance:
  exponential, true convergence, time constant x_slow/v_max = 0.1 s at full speed, ≈ 0.4 s
  from 3 cm to the 0.5 mm aim where the robot stops, :mod:`artpark_core.arrival`; stable
  at the swarm's 0.05 s control period).
* **Staged approach.** APPROACH plans the shortest forward Dubins path (turn radius
  1/(0.9·κ_max)) to a pre-dock pose G = (−L, 0, 0) behind the target (:func:`dubins_paths`)
  and tracks it — progress by projection onto the current arc or line, κ = κ_path + k_h·
  (ψ_path − atan(lateral/Δ) − ψ) (:func:`track_plan`) — replanning only when off the path.
  (Replanning every step instead, or steering a line-of-sight field capped at G, was measured
  to orbit G or chatter between words.) Arriving at G aligned, FINAL follows the line to the
  target, so the body has the last L metres to straighten. A robot already behind G and close
  enough to the line enters FINAL directly (:func:`can_enter_final`). If it nears the target
  without having converged, BACKOFF reverses the whole ``backoff_dist`` along the line
  (mirrored: the rear axle guides, and the body straightens in reverse too), then FINAL tries
  again — so the law cannot stall short of the pose.
* **Cusps where they pay.** Before planning, :func:`choose_backup` asks whether reversing
  straight first (0.15–1.2 m along the rear body's line) and then approaching is shorter, as
  a driver does in a tight spot; at most ``max_backups`` per manoeuvre.

**Reversing where shorter — the mirror.** The mechanism is symmetric: seen from the rear
body, the rear axle R is a "front axle" with heading ψr + π, joint angle −φ and lengths swapped.
:func:`mirror_state` maps the state to that mirrored robot in a mirrored target frame (origin
where R sits when docked, x reversed), and :func:`unmirror_command` maps its command back:

    ω = −ω',   v_R = −v',   v = (v_R·D − l1·l2·sin φ·ω)/(l1 + l2·cos φ)

(v_R: rear-axle speed, from the no-slip constraint of eqs 1–3). Docking in reverse (R guided
along the line from the +x side, P ends at the origin with ψ = 0, body straight) is the same
staged law run on the mirrored robot. At reset the controller estimates both path lengths
(:func:`approach_cost`) and picks the shorter mode; it re-decides while approaching only with
hysteresis, and never once in FINAL. Reversing in, the robot's front comes from beyond the
target (x > 0), where a leader's body stands when it docks to one: with ``beyond_free`` False
(the swarm's dock tasks) it always docks forward.

Every command is within the limits: a last common-factor scaling on (v, ω) (path preserved)
and no ω that pushes φ further past φ_lim.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from artpark_core.angles import wrap
from artpark_core.controllers.base import Controller, saturate_common
from artpark_core.kinematics import rear_axle, state_in_frame
from artpark_core.planning.dubins import Segment, dubins_paths, dubins_segments
from artpark_core.robot import RobotParams

APPROACH, FINAL, BACKOFF, BACKUP = "approach", "final", "backoff", "backup"
FORWARD, REVERSE = "forward", "reverse"


@dataclass(frozen=True)
class DockingTuning:
    """Geometry of the law (metres, radians). Defaults measured with ``bench-docking``."""

    lookahead: float = 0.2
    """Δ, line-of-sight lookahead on the docking line [m]."""
    predock: float = 0.8
    """L, the pre-dock point G = (−L, 0) the approach aims for [m]."""
    x_slow: float = 0.03
    """Speed ∝ remaining distance inside this distance of the target [m] (was 0.06 while the
    latch closed at the 5 mm boundary; 0.03 recovers the time the last 5 mm now take)."""
    phi_lim_deg: float = 50.0
    """Steady body angle allowed by κ_max (margin below the joint stop) [deg]."""
    enter_heading_deg: float = 60.0
    """APPROACH → FINAL once behind G with the heading error below this [deg]."""
    check_dist: float = 0.03
    """Within this distance of the target FINAL checks it has converged, else BACKOFF [m]."""
    backoff_dist: float = 0.45
    """BACKOFF reverses until this far behind the target [m]."""
    conv_y: float = 0.003
    conv_psi_deg: float = 0.6
    conv_phi_deg: float = 3.0
    """Converged enough to finish (lateral [m], heading, body angle) near the target."""
    min_speed_frac: float = 0.25
    """Lower bound of the speed reduction for |ω| ≤ ω_max, as a fraction of the wanted speed."""
    switch_ratio: float = 0.5
    """Re-choose forward/reverse while approaching only if the other is this much shorter
    (Dubins lengths jump as a word becomes infeasible: no flip-flopping)."""
    backup_candidates: tuple[float, ...] = (0.15, 0.3, 0.45, 0.6, 0.8, 1.0, 1.2)
    """Straight reversing distances considered before a forward approach [m]."""
    backup_margin: float = 0.1
    """Back up only if that shortens the path by more than this [m]."""
    max_backups: int = 2
    """At most this many back-ups per manoeuvre (no dithering)."""
    recheck_every: int = 50
    """While approaching, reconsider forward/reverse every this many commands."""
    enter_tol: float = 0.1
    """FINAL may start once x ≤ −L·(1 − enter_tol)."""
    enter_slope_deg: float = 30.0
    """FINAL needs |y| ≤ tan(this)·(−x − L/2): room to converge onto the line."""
    retry_y: float = 0.02
    """Missed the target by less than this: BACKOFF and retry; more: APPROACH again [m]."""
    dubins_frac: float = 0.9
    """Approach turns at this fraction of κ_max (margin for the body angle's lag)."""
    replan_dist: float = 0.15
    replan_heading_deg: float = 45.0
    """Replan the approach when this far off the planned path [m, deg]."""


def kappa_max(params: RobotParams, phi_lim: float) -> float:
    """κ_max with sin φ_lim = D(φ_lim)·κ_max: the steady turn at the body-angle margin [1/m]."""
    return math.sin(phi_lim) / (params.l2 + params.l1 * math.cos(phi_lim))


def los_heading(x: float, y: float, lookahead: float) -> float:
    """Line-of-sight heading to the docking line y = 0 (direction +x): aim at (x + Δ, 0),
    ψ_d = atan2(−y, Δ)."""
    return math.atan2(-y, lookahead)


def curvature_command(psi: float, psi_d: float, gain: float, kmax: float,
                      turn_sign: float = 0.0) -> float:
    """κ = k_h·wrap(ψ_d − ψ) clipped to ±κ_max. Near ±π, ``turn_sign`` (±1) keeps the turn's
    direction (no chattering between left and right U-turns)."""
    err = float(wrap(psi_d - psi))
    if turn_sign != 0.0 and abs(err) > 0.8 * math.pi and np.sign(err) != turn_sign:
        err = err + 2.0 * math.pi * turn_sign
    return float(np.clip(gain * err, -kmax, kmax))


def joint_rate_for_curvature(v: float, kappa: float, phi: float, l1: float, l2: float) -> float:
    """ω = v·(D·κ − sin φ)/l2, so that ψ̇ = κ·v exactly (eq. 3 inverted)."""
    d = l2 + l1 * math.cos(phi)
    return v * (d * kappa - math.sin(phi)) / l2


def speed_for_joint_rate(v_ref: float, kappa: float, phi: float, params: RobotParams,
                         min_frac: float) -> float:
    """|v| ≤ |v_ref| lowered so that ω of :func:`joint_rate_for_curvature` stays ≤ ω_max.

    Not below ``min_frac``·|v_ref| (then ω saturates instead and the feedback absorbs it).
    """
    lim = params.limits
    if lim.omega_max is None or v_ref == 0.0:
        return v_ref
    rate = abs(joint_rate_for_curvature(1.0, kappa, phi, params.l1, params.l2))
    if rate * abs(v_ref) <= lim.omega_max:
        return v_ref
    scale = max(lim.omega_max / (rate * abs(v_ref)), min_frac)
    return v_ref * scale


def mirror_state(state: np.ndarray, params: RobotParams) -> np.ndarray:
    """[x, y, ψ, φ] → the mirrored robot's state in the mirrored target frame (an involution).

    The mirrored robot's guide point is R (rear axle), its heading ψr + π, its joint angle −φ.
    The mirrored frame has its origin where R sits when docked, (−(l1 + l2), 0), and its x axis
    along −x: so x' = −(R_x + l1 + l2), y' = −R_y, ψ' = ψ − φ (= ψr), φ' = −φ.
    """
    x, y, psi, phi = (float(c) for c in state)
    rx, ry = rear_axle(x, y, psi, phi, params.l1, params.l2)
    return np.array([-(rx + params.l1 + params.l2), -ry, float(wrap(psi - phi)), -phi])


def unmirror_command(v_m: float, omega_m: float, phi: float,
                     params: RobotParams) -> tuple[float, float]:
    """The mirrored robot's command (v', ω') → ours (v, ω); φ is our body angle.

    ω = −ω'; the mirrored speed is the rear axle's, v_R = −v', and the no-slip constraints give
    v_R = (v·(l1 + l2 cos φ) + l1·l2·sin φ·ω)/D, D = l2 + l1 cos φ; solved for v.
    """
    l1, l2 = params.l1, params.l2
    omega = -omega_m
    v_r = -v_m
    d = l2 + l1 * math.cos(phi)
    v = (v_r * d - l1 * l2 * math.sin(phi) * omega) / (l1 + l2 * math.cos(phi))
    return v, omega


@dataclass
class _Stage:
    """Memory of one staged forward law: stage, turn direction kept near ±π, the approach
    plan and the segment being tracked, back-ups done and the current one."""

    stage: str = APPROACH
    turn_sign: float = 0.0
    plan: list[Segment] | None = None
    seg: int = 0
    backups: int = 0
    backup_frame: np.ndarray | None = None
    backup_dist: float = 0.0


def can_enter_final(state: np.ndarray, tuning: DockingTuning) -> bool:
    """Behind the pre-dock point (within ``enter_tol``) and heading roughly along the
    line-of-sight field: the straight final stage converges from here."""
    x, y, psi = float(state[0]), float(state[1]), float(state[2])
    if x > -tuning.predock * (1.0 - tuning.enter_tol):
        return False
    if abs(y) > math.tan(math.radians(tuning.enter_slope_deg)) * (-x - 0.5 * tuning.predock):
        return False  # too far off the line to converge before the target
    err = float(wrap(los_heading(x, y, tuning.lookahead) - psi))
    return abs(err) < math.radians(tuning.enter_heading_deg)


def approach_plan(state: np.ndarray, tuning: DockingTuning, rho: float
                  ) -> tuple[str, tuple[float, float, float]]:
    """Shortest Dubins path (radius ρ) from [x, y, ψ] to the pre-dock pose (−L, 0, 0).

    The plan is then tracked, not recomputed each step (:func:`track_plan`).
    """
    paths = dubins_paths(state[:3], (-tuning.predock, 0.0, 0.0), rho)
    best = min(paths, key=lambda w: sum(paths[w]))
    return best, paths[best]


def approach_cost(state: np.ndarray, tuning: DockingTuning, rho: float) -> float:
    """Path length [m] of the staged forward docking from ``state`` (its own frame):
    the line from behind G, else the Dubins path to G plus the final straight L."""
    if can_enter_final(state, tuning):
        return float(abs(state[0]) + abs(state[1]))
    _, segs = approach_plan(state, tuning, rho)
    return sum(segs) + tuning.predock


def track_plan(state: np.ndarray, params: RobotParams, tuning: DockingTuning, mem: _Stage,
               kmax: float, k_h: float) -> float:
    """Curvature to follow the Dubins plan to the pre-dock pose G (planned when missing).

    Progress along the current segment by projection; κ = κ_path + k_h·(ψ_d − ψ) with the
    line-of-sight correction ψ_d = ψ_path − atan(lateral/Δ), clipped to ±κ_max (the plan turns
    at ``dubins_frac``·κ_max, leaving room for the correction). Replans when off the path by
    more than ``replan_dist`` or ``replan_heading_deg``, and when the plan is used up.
    """
    x, y, psi = float(state[0]), float(state[1]), float(state[2])
    rho = 1.0 / (tuning.dubins_frac * kmax)
    for _attempt in range(2):
        if mem.plan is None:
            word, lengths = approach_plan(state, tuning, rho)
            mem.plan = dubins_segments(state, word, lengths, rho) or [
                Segment(x, y, psi, 0.0, 1e-3)]
            mem.seg = 0
        s_along, lateral, h_path = mem.plan[mem.seg].project(x, y)
        while s_along >= mem.plan[mem.seg].length and mem.seg + 1 < len(mem.plan):
            mem.seg += 1
            s_along, lateral, h_path = mem.plan[mem.seg].project(x, y)
        seg = mem.plan[mem.seg]
        lost = (abs(lateral) > tuning.replan_dist
                or abs(float(wrap(h_path - psi))) > math.radians(tuning.replan_heading_deg)
                or s_along > seg.length + tuning.lookahead)
        if not lost:
            break
        mem.plan = None
    psi_d = h_path - math.atan(lateral / tuning.lookahead)
    kappa_ff = seg.kappa if s_along < seg.length else 0.0
    return float(np.clip(kappa_ff + k_h * float(wrap(psi_d - psi)), -kmax, kmax))


def reverse_along_line(state: np.ndarray, params: RobotParams, tuning: DockingTuning,
                       v_max: float, phi_lim: float, k_h: float) -> tuple[float, float]:
    """Back up with the rear axle following the x axis of ``state``'s frame (R on y = 0,
    heading −x): the mirrored robot drives forward along its line-of-sight field, so the body
    straightens in reverse too."""
    m_params = params.mirrored()
    ms = mirror_state(state, params)
    psi_d = los_heading(ms[0], ms[1], tuning.lookahead)
    kappa = curvature_command(ms[2], psi_d, k_h, kappa_max(m_params, phi_lim))
    v_m = speed_for_joint_rate(v_max, kappa, ms[3], m_params, tuning.min_speed_frac)
    om_m = joint_rate_for_curvature(v_m, kappa, ms[3], m_params.l1, m_params.l2)
    return unmirror_command(v_m, om_m, float(state[3]), params)


def choose_backup(state: np.ndarray, params: RobotParams, tuning: DockingTuning,
                  rho: float) -> tuple[float, np.ndarray]:
    """Is backing up straight first shorter (a cusp, like a driver's three-point turn)?

    Candidates d in ``backup_candidates``: reverse d along the rear body's line (the body
    straightens, P ends (l1 + l2) ahead of R on that line), then the forward approach. Returns
    (d, frame) — d = 0 when going forward now is as short — with the line frame: origin where P
    is when R sits at its current position and the body is straight, x along ψr.
    """
    x, y, psi, phi = (float(c) for c in state)
    psr = psi - phi
    u = np.array([math.cos(psr), math.sin(psr)])
    rx, ry = rear_axle(x, y, psi, phi, params.l1, params.l2)
    origin = np.array([rx, ry]) + (params.l1 + params.l2) * u
    frame = np.array([origin[0], origin[1], psr])
    best_d, best = 0.0, approach_cost(state, tuning, rho) - tuning.backup_margin
    for d in tuning.backup_candidates:
        p = origin - d * u
        cost = d + approach_cost(np.array([p[0], p[1], psr, 0.0]), tuning, rho)
        if cost < best:
            best_d, best = d, cost
    return best_d, frame


def staged_command(state: np.ndarray, params: RobotParams, tuning: DockingTuning,
                   mem: _Stage, done: bool) -> tuple[float, float]:
    """One step of the staged forward law (APPROACH → FINAL ⇄ BACKOFF) in its own frame.

    ``state`` is [x, y, ψ, φ] of the guide point in the frame where docking means
    (0, 0, 0) approached along +x; ``done``: the true docking errors (lateral, heading, body
    angle; always of P in the target frame) are small enough to finish. Returns (v, ω) before
    the final limit check.
    """
    x, y, psi, phi = (float(c) for c in state)
    lim = params.limits
    v_max = lim.v_max if lim.v_max is not None else 0.3
    phi_lim = math.radians(tuning.phi_lim_deg)
    if lim.phi_max is not None:
        phi_lim = min(phi_lim, 0.9 * lim.phi_max)
    kmax = kappa_max(params, phi_lim)
    k_h = 4.0 / tuning.lookahead

    if mem.stage == APPROACH and can_enter_final(state, tuning):
        mem.stage = FINAL
        mem.plan = None
    if mem.stage == FINAL:
        psi_final = los_heading(x, y, tuning.lookahead)
        if abs(float(wrap(psi_final - psi))) > math.radians(120.0) or x > 0.1:
            mem.stage = APPROACH  # lost the line: start over
        elif x > -tuning.check_dist and not done:
            near = abs(y) < tuning.retry_y and abs(float(wrap(psi))) < math.radians(10.0)
            mem.stage = BACKOFF if near else APPROACH
    if mem.stage == BACKOFF and x < -tuning.backoff_dist:
        # the whole way back, always: deciding on a noisy "converged" here would chatter
        mem.stage = FINAL

    if mem.stage == APPROACH and mem.plan is None and mem.backups < tuning.max_backups:
        d, frame = choose_backup(state, params, tuning, 1.0 / (tuning.dubins_frac * kmax))
        if d > 0.0:
            mem.stage, mem.backup_frame, mem.backup_dist = BACKUP, frame, d
            mem.backups += 1
    if mem.stage == BACKUP:
        assert mem.backup_frame is not None
        local = state_in_frame(state, mem.backup_frame)
        if mirror_state(local, params)[0] >= mem.backup_dist:
            mem.stage, mem.plan = APPROACH, None
            return staged_command(state, params, tuning, mem, done)
        return reverse_along_line(local, params, tuning, v_max, phi_lim, k_h)

    if mem.stage == BACKOFF:
        return reverse_along_line(state, params, tuning, v_max, phi_lim, k_h)

    if mem.stage == APPROACH:
        kappa = track_plan(state, params, tuning, mem, kmax, k_h)
        v = speed_for_joint_rate(v_max, kappa, phi, params, tuning.min_speed_frac)
        return v, joint_rate_for_curvature(v, kappa, phi, params.l1, params.l2)
    else:  # FINAL
        psi_d = los_heading(x, y, tuning.lookahead)
        v_ref = v_max * float(np.clip(-x / tuning.x_slow, -1.0, 1.0))
    err = float(wrap(psi_d - psi))
    if abs(err) > 0.8 * math.pi:
        if mem.turn_sign == 0.0:
            mem.turn_sign = 1.0 if err >= 0 else -1.0
    else:
        mem.turn_sign = 0.0
    kappa = curvature_command(psi, psi_d, k_h, kmax, mem.turn_sign)
    v = speed_for_joint_rate(v_ref, kappa, phi, params, tuning.min_speed_frac)
    omega = joint_rate_for_curvature(v, kappa, phi, params.l1, params.l2)
    return v, omega


def converged(state: np.ndarray, tuning: DockingTuning) -> bool:
    """Lateral error, heading and body angle of [x, y, ψ, φ] (target frame) small enough to
    finish the final straight (else BACKOFF and try again)."""
    _, y, psi, phi = (float(c) for c in state)
    return (abs(y) <= tuning.conv_y and abs(float(wrap(psi))) <= math.radians(tuning.conv_psi_deg)
            and abs(phi) <= math.radians(tuning.conv_phi_deg))


def limit_command(v: float, omega: float, phi: float, params: RobotParams,
                  phi_lim: float | None = None) -> tuple[float, float]:
    """Within the limits: no ω pushing φ past the stop, then one common factor on (v, ω)."""
    lim = params.limits
    stop = lim.phi_max if phi_lim is None else phi_lim
    if stop is not None and ((phi >= stop and omega > 0) or (phi <= -stop and omega < 0)):
        omega = 0.0
    return saturate_common(v, omega, params)


class DockingController(Controller):
    """Curvature-steered staged docking, forward or mirrored (reverse); see the module doc."""

    name = "docking"
    default_gains: tuple[float, ...] = ()

    def __init__(self, params: RobotParams, gains: Sequence[float] | None = None,
                 tuning: DockingTuning | None = None) -> None:
        super().__init__(params, gains)
        self.tuning = tuning or DockingTuning()
        self._m_params = params.mirrored()
        phi_lim = math.radians(self.tuning.phi_lim_deg)
        if params.limits.phi_max is not None:
            phi_lim = min(phi_lim, 0.9 * params.limits.phi_max)
        self._radius = 1.0 / (self.tuning.dubins_frac * kappa_max(params, phi_lim))
        self.reset()

    def reset(self, polar0: np.ndarray | None = None) -> None:
        self.mode: str | None = None
        self._calls = 0
        self._mem = _Stage()
        self.stage_log: list[str] = []

    # -- mode choice ---------------------------------------------------------------------

    def costs(self, state: np.ndarray) -> dict[str, float]:
        """Estimated path length of docking forward and in reverse from ``state`` [m]."""
        s = np.asarray(state, dtype=float)
        return {
            FORWARD: approach_cost(s, self.tuning, self._radius),
            REVERSE: approach_cost(mirror_state(s, self.params), self.tuning, self._radius),
        }

    def _choose_mode(self, state: np.ndarray) -> None:
        self._calls += 1
        if self.mode is not None and (self._mem.stage != APPROACH
                                      or self._calls % self.tuning.recheck_every):
            return
        if not self.beyond_free:  # reversing in comes from beyond the target: a leader's body
            if self.mode == REVERSE:
                self._mem = _Stage()
            self.mode = FORWARD
            return
        c = self.costs(state)
        best = min(c, key=c.__getitem__)
        if self.mode is None:
            self.mode = best
        elif (best != self.mode and self._mem.stage == APPROACH
              and c[best] < self.tuning.switch_ratio * c[self.mode]):
            self.mode = best
            self._mem = _Stage()

    # -- interface -----------------------------------------------------------------------

    def command(self, state: np.ndarray) -> tuple[float, float]:
        s = np.asarray(state, dtype=float)
        if not np.all(np.isfinite(s)):
            return 0.0, 0.0  # no estimate yet: wait
        self._choose_mode(s)
        phi = float(s[3])
        done = converged(s, self.tuning)
        if self.mode == FORWARD:
            v, omega = staged_command(s, self.params, self.tuning, self._mem, done)
        else:
            ms = mirror_state(s, self.params)
            v_m, om_m = staged_command(ms, self._m_params, self.tuning, self._mem, done)
            v, omega = unmirror_command(v_m, om_m, phi, self.params)
        if not self.stage_log or self.stage_log[-1] != f"{self.mode}:{self._mem.stage}":
            self.stage_log.append(f"{self.mode}:{self._mem.stage}")
        return limit_command(v, omega, phi, self.params)

    def progress(self, state: np.ndarray) -> float:
        """Remaining path length [m] of the current mode — the rest of the
        approach plan plus L while approaching, the distance along the line in FINAL (NaN
        before the first command). Cheap: no planning here."""
        mem = self._mem
        if self.mode is None:
            return float("nan")
        s = np.asarray(state, dtype=float)
        if self.mode == REVERSE:
            s = mirror_state(s, self.params)
        if mem.stage == APPROACH and mem.plan:
            rest = sum(seg.length for seg in mem.plan[mem.seg + 1:])
            s_along = mem.plan[mem.seg].project(float(s[0]), float(s[1]))[0]
            return float(rest + max(mem.plan[mem.seg].length - s_along, 0.0)
                         + self.tuning.predock)
        return float(abs(s[0]) + abs(s[1]))
