"""An extended Kalman filter on the target-frame pose, fed by beacon bearings (estimator "ekf").

State ``s = [x, y, ψ]`` (P and the front heading in the target frame), covariance ``P`` (3, 3);
φ comes straight from the joint encoder.

* **Prediction** — eqs 1–3 over one control period under the command (v, ω) that was applied,
  with φ from the encoder: ψ advances by ∫(v·sin φ + l2·φ̇)/(l2 + l1·cos φ) dt (eq. 3, φ
  interpolated linearly between the two encoder readings; φ̇ is the encoder's, which also knows
  when the joint sat on its stop), then x, y by eqs 1–2 at the mid-interval heading.
  Jacobian :func:`predict_jacobian`; process noise grows with the distance driven
  (:attr:`EkfEstimator.q_dist`, :attr:`EkfEstimator.q_heading`: wheel slip, model error),
  plus a random walk in time whose std shrinks as (r/1 m)² within 1 m of the nearest beacon
  (:attr:`EkfEstimator.q_time_range`), so that the filter averages where it can.
* **Update** — two kinds, by how well the prior is known:

  - *coarse* (position std above ``linearise_frac`` = 2 % of the range to the beacons, i.e.
    far away or just initialised): the resected pose as a *linear* measurement of the state,
    with the resection's first-order covariance R_z = σ²·H⁻¹H⁻ᵀ (H = ∂h/∂s at the prior, the
    bearing Jacobian :func:`bearing_jacobian`, rows (dy_i/r_i², −dx_i/r_i², −1)). A bearing
    update linearised at a poor prior is overconfident far away (measured: 0.7 m error with a
    claimed 3 cm); the linear pose update is not.
  - *fine* (otherwise, and wherever the resection fails or a beacon is not seen): the
    bearings themselves, one at a time (measurement model :mod:`artpark_core.sensing`, innovations
    wrapped, R = σ²), free of the resection's nonlinear bias. One or two bearings still inform.

  Near the circle through the beacons the bearings do not fix the pose (DESIGN §4): there the
  Jacobian is near-singular and the filter simply learns little, instead of taking a wrong fix.
* **Gating** — the normalised innovation squared (νᵀS⁻¹ν of the pose, ν²/S of each bearing)
  is compared with the χ² 0.999 quantile; outlying samples are dropped. After
  ``reinit_after`` rejected updates in a row the filter re-initialises from a good resection
  (it had lost track).
* **Initialisation** — from the first resection whose quality predicts a position error below
  ``init_max_error`` (:func:`artpark_core.positioning.position_error_std`); until then it
  returns NaN (the controllers wait). Beyond that, where beacons are unusable (too far, out of
  range, NaN), it keeps predicting: dead reckoning.
"""

from __future__ import annotations

import math

import numpy as np

from artpark_core.angles import wrap
from artpark_core.estimation.base import Estimator
from artpark_core.kinematics import heading_rate
from artpark_core.plant import clip_command
from artpark_core.positioning import position_error_std, resect
from artpark_core.robot import RobotParams
from artpark_core.sensing import bearing_jacobian, bearing_row

CHI2_999 = {1: 10.83, 2: 13.82, 3: 16.27}
"""χ² quantiles at 0.999 for 1–3 degrees of freedom (innovation gate)."""


def predict_pose(s: np.ndarray, v: float, phi0: float, phi1: float, dt: float,
                 l1: float, l2: float) -> tuple[np.ndarray, float]:
    """Eqs 1–3 over ``dt``: pose (3,) → pose (3,), and the mid-interval heading.

    φ moves linearly from ``phi0`` to ``phi1`` (encoder readings); ψ̇ of eq. 3 is integrated
    by Simpson's rule, x and y with the heading at mid-interval.
    """
    omega = (phi1 - phi0) / dt

    def psi_dot(phi: float) -> float:
        return heading_rate(phi, v, omega, l1, l2)  # eq. 3

    phim = 0.5 * (phi0 + phi1)
    dpsi_half = dt / 12.0 * (psi_dot(phi0) + 4.0 * psi_dot(0.5 * (phi0 + phim)) + psi_dot(phim))
    dpsi = dt / 6.0 * (psi_dot(phi0) + 4.0 * psi_dot(phim) + psi_dot(phi1))
    psi_mid = float(s[2]) + dpsi_half
    out = np.array([s[0] + v * dt * math.cos(psi_mid), s[1] + v * dt * math.sin(psi_mid),
                    float(wrap(s[2] + dpsi))])
    return out, psi_mid


def predict_jacobian(v: float, dt: float, psi_mid: float) -> np.ndarray:
    """F = ∂(predicted pose)/∂(pose) (3, 3) of :func:`predict_pose` (Δψ does not depend on the
    pose, so ∂ψ_mid/∂ψ = 1)."""
    return np.array([[1.0, 0.0, -v * dt * math.sin(psi_mid)],
                     [0.0, 1.0, v * dt * math.cos(psi_mid)],
                     [0.0, 0.0, 1.0]])


class EkfEstimator(Estimator):
    """EKF on [x, y, ψ] with bearing updates, gating and dead reckoning (see the module doc)."""

    def __init__(
        self, params: RobotParams, beacons: np.ndarray, sigma: float | None = None
    ) -> None:
        super().__init__(params, beacons, sigma)
        self.sigma_floor = math.radians(0.01)
        self.q_dist = 0.01
        """Position process noise per metre driven [m/√m·…]: std = q_dist·|v|·dt + floor."""
        self.q_heading = math.radians(0.5)
        """Heading process noise per metre driven [rad]."""
        self.q_time_pos = 0.1
        self.q_time_heading = math.radians(1.0)
        """Random-walk process noise per √second (position [m], heading [rad]): a floor that
        keeps the filter from trusting its own far-range linearisation too much."""
        self.q_time_range = 1.0
        """Within this range of the nearest beacon [m] the random-walk floor's std shrinks with
        (r / q_time_range)², as the resection's error does (DESIGN §4): near the target the
        linearisation is good and the filter may average over many samples (at the docking
        pose, r ≈ 6 cm, a single resection is off by ~0.6 mm at σ = 0.2°)."""
        self.init_max_error = 1.0
        self.linearise_frac = 0.02
        """Bearing updates once the position std is below this fraction of the range."""
        self.reinit_after = 20
        self.reset(None)

    def reset(self, state0: np.ndarray | None = None) -> None:
        super().reset(state0)
        self.s: np.ndarray | None = None
        self.P = np.eye(3)
        self._phi_prev: float | None = None
        self._rejected = 0
        self.nis = float("nan")
        if state0 is not None:
            self.s = np.asarray(state0, dtype=float)[:3].copy()
            self.P = np.diag([1e-4, 1e-4, 1e-4])

    # -- pieces -----------------------------------------------------------------------------

    def _r_sigma(self) -> float:
        return max(float(self.sigma), self.sigma_floor)

    def _try_init(self, b: np.ndarray) -> bool:
        pose, q = resect(b, self.beacons)
        self.resection_quality = float(q)
        if not np.all(np.isfinite(pose)):
            return False
        sp = float(position_error_std(q, self._r_sigma(), self.beacons))
        if not sp <= self.init_max_error:
            return False
        r = float(np.min(np.hypot(*(self.beacons - pose[:2]).T)))
        sh = self._r_sigma() + sp / max(r, 1e-6)
        self.s = np.asarray(pose, dtype=float).copy()
        self.P = np.diag([(2 * sp) ** 2, (2 * sp) ** 2, (2 * sh) ** 2])
        self._rejected = 0
        return True

    def _predict(self, u_prev: np.ndarray, phi: float, dt: float) -> None:
        assert self.s is not None
        v = clip_command(u_prev, self.params.limits)[0]
        phi0 = phi if self._phi_prev is None else self._phi_prev
        self.s, psi_mid = predict_pose(self.s, v, phi0, phi, dt, self.params.l1, self.params.l2)
        f = predict_jacobian(v, dt, psi_mid)
        ds = abs(v) * dt
        r_min = float(np.min(np.hypot(*(self.beacons - self.s[:2]).T)))
        near = min(1.0, (r_min / self.q_time_range) ** 4)  # variance: std ∝ r²
        qp = (self.q_dist * ds) ** 2 + near * self.q_time_pos ** 2 * dt
        q = np.diag([qp, qp, (self.q_heading * ds) ** 2
                     + near * self.q_time_heading ** 2 * dt])
        self.P = f @ self.P @ f.T + q

    def _update(self, b: np.ndarray) -> None:
        """While the pose is uncertain compared with the range to the beacons, a resected-pose
        update (linear: robust to a poor prior); once the prior is good enough to linearise
        the bearings about it, bearing by bearing (no resection bias)."""
        assert self.s is not None
        r_min = float(np.min(np.hypot(*(self.beacons - self.s[:2]).T)))
        coarse = math.sqrt(self.P[0, 0] + self.P[1, 1]) > self.linearise_frac * r_min
        if coarse and np.all(np.isfinite(b)):
            pose, q = resect(b, self.beacons)
            self.resection_quality = float(q)
            if np.all(np.isfinite(pose)) and self._update_pose(np.asarray(pose, float)):
                return
        self._update_bearings(b)

    def _update_pose(self, z: np.ndarray) -> bool:
        """Linear update with the resected pose z = [x, y, ψ], R_z = σ²·H⁻¹H⁻ᵀ (H the bearing
        Jacobian: three bearings ↔ three unknowns, so the resection is h⁻¹ and its
        first-order covariance is that). H is taken at the prior, not at z: R ∝ r⁴ far away, and
        evaluated at each noisy z it would trust the samples that happen to land close
        (measured: overconfident by 10×). Linear in the state: a poor prior far away cannot
        corrupt the linearisation. Mahalanobis gate; False when H is singular (near the circle
        through the beacons) so that the caller falls back to bearing updates."""
        assert self.s is not None
        h = bearing_jacobian(self.s, self.beacons)
        try:
            h_inv = np.linalg.inv(h)
        except np.linalg.LinAlgError:
            return False
        r = self._r_sigma() ** 2 * (h_inv @ h_inv.T)
        nu = z - self.s
        nu[2] = wrap(float(nu[2]))
        s_cov = self.P + r
        try:
            s_inv = np.linalg.inv(s_cov)
        except np.linalg.LinAlgError:
            return False
        self.nis = float(nu @ s_inv @ nu)
        if self.nis > CHI2_999[3]:
            self._rejected += 1
            return True
        self._rejected = 0
        k = self.P @ s_inv
        i_k = np.eye(3) - k
        self.s = self.s + k @ nu
        self.s[2] = wrap(float(self.s[2]))
        self.P = i_k @ self.P @ i_k.T + k @ r @ k.T  # Joseph form
        return True

    def _update_bearings(self, b: np.ndarray) -> None:
        """Sequential scalar updates, one bearing at a time (independent noise: the same
        posterior as the batch update for a linear model; each later bearing is linearised at
        the already-updated pose, which helps far away). Plain floats: this is the hot path."""
        assert self.s is not None
        r = self._r_sigma() ** 2
        x, y, psi = (float(c) for c in self.s)
        p = [[float(self.P[i, j]) for j in range(3)] for i in range(3)]
        seen = [i for i in range(len(b)) if math.isfinite(float(b[i]))]
        if not seen:
            return
        # gate at the prior: one outlying bearing drops the whole sample
        for i in seen:
            h, hx, hy, hp = bearing_row(x, y, psi, float(self.beacons[i, 0]),
                                        float(self.beacons[i, 1]))
            nu = wrap(float(b[i]) - h)
            ph = [p[k][0] * hx + p[k][1] * hy + p[k][2] * hp for k in range(3)]
            s_var = hx * ph[0] + hy * ph[1] + hp * ph[2] + r
            if not nu * nu <= CHI2_999[1] * s_var:
                self._rejected += 1
                self.nis = float("nan")
                return
        self._rejected = 0
        nis = 0.0
        for i in seen:
            h, hx, hy, hp = bearing_row(x, y, psi, float(self.beacons[i, 0]),
                                        float(self.beacons[i, 1]))
            nu = wrap(float(b[i]) - h)
            ph = [p[k][0] * hx + p[k][1] * hy + p[k][2] * hp for k in range(3)]  # P Hᵀ
            s_var = hx * ph[0] + hy * ph[1] + hp * ph[2] + r
            nis += nu * nu / s_var
            k = [ph[0] / s_var, ph[1] / s_var, ph[2] / s_var]
            x, y, psi = x + k[0] * nu, y + k[1] * nu, psi + k[2] * nu
            # P ← P − K S Kᵀ (symmetric form of (I − K H) P)
            p = [[p[a][c] - k[a] * s_var * k[c] for c in range(3)] for a in range(3)]
        self.nis = nis
        self.s = np.array([x, y, wrap(psi)])
        pm = np.array(p)
        self.P = 0.5 * (pm + pm.T)

    # -- interface --------------------------------------------------------------------------

    def update(self, bearings: np.ndarray | None, phi: float, u_prev: np.ndarray,
               dt: float) -> np.ndarray:
        b = None if bearings is None else np.asarray(bearings, dtype=float)
        self.resection_quality = math.nan
        self.position_std = math.nan
        if self.s is None:
            if b is not None and np.all(np.isfinite(b)):
                self._try_init(b)
        else:
            self._predict(u_prev, phi, dt)
            if b is not None:
                self._update(b)
                if self._rejected >= self.reinit_after and np.all(np.isfinite(b)):
                    self._try_init(b)
        self._phi_prev = float(phi)
        if self.s is None:
            self.estimate = np.array([np.nan, np.nan, np.nan, phi])
        else:
            self.estimate = np.array([self.s[0], self.s[1], self.s[2], phi])
            self.position_std = math.sqrt(max(float(self.P[0, 0] + self.P[1, 1]), 0.0))
        return self.estimate
