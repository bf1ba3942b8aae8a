"""Target-state estimation: a Kalman filter per target and a tracker over several targets (docs/design.md §3.7).

Localization (Eqs. 37–41) gives target *positions*; the formation controller needs the target
state ``χ = [p_n, p_e, v_n, v_e]`` (paper Section 3, ``χ(t) ∈ R⁴``). The paper does not say how the velocity is
obtained; here it is estimated by a linear Kalman filter on the horizontal plane, fed by every
reconnaissance quadrotor that sees the target, each with its own measurement covariance
(:func:`encircle.perception.localize.localization_covariance` gives one from the error model).

Motion models (continuous white-noise models, discretized exactly):

* ``"cv"`` — constant velocity, state ``[n, e, v_n, v_e]``, white acceleration of spectral density
  ``accel_psd`` (m²/s³): per axis ``Q = q [[dt³/3, dt²/2], [dt²/2, dt]]``;
* ``"ca"`` — constant acceleration, state ``[n, e, v_n, v_e, a_n, a_e]``, white jerk of spectral density
  ``jerk_psd`` (m²/s⁵): per axis ``Q = q [[dt⁵/20, dt⁴/8, dt³/6], [dt⁴/8, dt³/3, dt²/2], [dt³/6, dt²/2, dt]]``;
* ``"ctrv"`` — constant turn rate and velocity (a ground vehicle moves along its heading), state
  ``[n, e, ψ, s, ω]`` (heading, speed, turn rate), an extended Kalman filter (:class:`CtrvTargetFilter`):
  exact CTRV motion ``ṅ = s cos ψ, ė = s sin ψ, ψ̇ = ω``, white along-track acceleration of spectral
  density ``speed_accel_psd`` (m²/s³; per step ``q [[dt³/3 uuᵀ, dt²/2 u], [dt²/2 uᵀ, dt]]`` on
  ``(n, e, s)``, u the heading) and white turn-rate acceleration ``turn_accel_psd`` (rad²/s³, the CV block
  on ``(ψ, ω)``). The heading and turn rate are estimated from the positions with the motion's own
  constraint (no sideways velocity), instead of from the velocity's direction afterwards. A track
  starts as ``"cv"`` (``accel_psd``) and turns into CTRV once the speed exceeds ``ctrv_start_sigmas``
  standard deviations of the velocity (the heading is then known well enough to linearize around); its
  ψ̇ then starts at 0 with σ 0.1 rad/s. Its estimates report ``χ`` and the 4×4 covariance of
  ``[n, e, v_n, v_e]`` (first order), plus ``heading``, ``turn_rate`` and their covariance;
* ``"imm"`` — interacting multiple models (:class:`ImmTargetFilter`): two CV models on ``[n, e, v_n, v_e]``,
  a quiet one (``accel_psd``: smooth on straight segments) and a manoeuvre one (``imm_manoeuvre_accel_psd``:
  its velocity follows a turn quickly), switching as a continuous-time Markov chain with mean sojourn
  times ``imm_quiet_sojourn_s`` / ``imm_manoeuvre_sojourn_s`` (:func:`imm_transition`), mixed by their
  innovation likelihoods; the estimate is the moment-matched mixture (a CV estimate: ``χ`` and its 4×4
  covariance, the spread between the models included).

Policies (documented choices; the paper is silent on all of them):

* **Time**: each measurement carries its image time; the filter is predicted to that time, then updated.
* **Out-of-order measurements**: the tracker holds incoming measurements in a re-ordering buffer of
  ``reorder_buffer_s`` seconds and processes them in time order once they are older than
  ``t_now − reorder_buffer_s`` (default 0: processed at once). A measurement older than its track's filter
  time when it is processed is **dropped** and counted (``stale``) per target and per source.
* **Gating**: a measurement is accepted when its squared Mahalanobis innovation distance
  ``d² = νᵀ S⁻¹ ν`` is below the chi-square quantile with 2 degrees of freedom at ``gate_probability``;
  rejected measurements are counted per target and per source. After ``max_consecutive_rejections``
  rejections in a row (0 = never) the track is re-initialized at the latest measurement (the target has
  manoeuvred away from the model; counted as ``reinit``).
* **Track start**: a track is created (tentative) at the first measurement of a target, at that position
  with zero velocity (and acceleration) and standard deviations ``init_vel_sigma`` (``init_acc_sigma``);
  it becomes *confirmed* once it has ``confirm_hits`` accepted measurements within ``confirm_window_s``
  (default 1 hit: the first hit confirms). Only confirmed tracks are reported by default.
* **Track loss**: a track with no accepted measurement for more than ``loss_timeout_s`` is dropped at the
  next :meth:`TargetTracker.step`; a later measurement starts a new track.
* **Association**: by the measurement's ``target_id`` when given; unlabelled measurements
  (``target_id=None``) go to the live track with the smallest gated Mahalanobis distance (greedy nearest
  neighbour), or start a new track with an automatic id (``auto_id_start``, counting up) if none gates and
  ``spawn_unassociated`` is set.
* **Minimum separation** (``min_separation_m``, default 1.5 m, below a car's width; 0 = off): two targets'
  centres are never that close. An unlabelled measurement that gates on no track but lies within
  ``min_separation_m`` of a live track's prediction is a *rejected measurement of that track* (counted;
  ``max_consecutive_rejections`` of them in a row re-initialize it), not a new target; and two live
  tracks whose positions come within ``min_separation_m`` of each other, one of them started by an
  unlabelled measurement, are one target: the unlabelled one, else the one with fewer accepted updates
  (then the younger), is dropped (counted as ``merged``; two labelled tracks are never merged). Without this rule, one
  measurement just outside the 99.73 % gate — about one in 370, every ~20 s at 20 Hz — started a second
  track on the same car, and from then on the nearest-neighbour rule split that car's measurements
  between the two tracks by side, biasing both (a reconnaissance agent's estimate of the car it follows
  went from 0.08 to 0.15–0.23 m in the Table 3 run, docs/design.md §7).
"""

from __future__ import annotations

import heapq
import itertools
from collections import defaultdict, deque
from collections.abc import Hashable
from dataclasses import dataclass, field

import numpy as np

from encircle.perception.settings import TargetFilterConfig

__all__ = [
    "TargetFilterConfig",
    "Measurement",
    "TargetEstimate",
    "KalmanTargetFilter",
    "CtrvTargetFilter",
    "ImmTargetFilter",
    "imm_transition",
    "make_filter",
    "ctrv_transition",
    "ctrv_process_noise",
    "TargetTracker",
    "transition_matrix",
    "process_noise",
]


@dataclass(frozen=True)
class Measurement:
    """A localized target position (horizontal NED, m) from one reconnaissance quadrotor.

    ``cov`` is the 2×2 measurement covariance (m²) of ``(n, e)``; ``target_id`` ``None`` = unlabelled.
    """

    t: float
    position: np.ndarray
    cov: np.ndarray
    source_id: Hashable = 0
    target_id: Hashable | None = None


@dataclass(frozen=True)
class TargetEstimate:
    """Filtered target state ``χ`` at time ``t``: position ``(2,)``, velocity ``(2,)``, acceleration
    ``(2,)`` (CA only, else ``None``), and the full state covariance."""

    target_id: Hashable
    t: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray | None
    covariance: np.ndarray
    confirmed: bool
    n_updates: int
    last_update_t: float
    heading: float | None = None  # CTRV: ψ (rad) and ψ̇ (rad/s) with their 2×2 covariance; else None
    turn_rate: float | None = None
    heading_cov: np.ndarray | None = None

    @property
    def chi(self) -> np.ndarray:
        """The paper's ``χ = [p_n, p_e, v_n, v_e]``."""
        return np.concatenate([self.position, self.velocity])

    @property
    def position_sigma(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance)[:2])


def _axis_blocks(model: str, dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    if model == "cv":
        F1 = np.array([[1.0, dt], [0.0, 1.0]])
        Q1 = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    else:
        F1 = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        Q1 = q * np.array(
            [
                [dt**5 / 20, dt**4 / 8, dt**3 / 6],
                [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                [dt**3 / 6, dt**2 / 2, dt],
            ]
        )
    return F1, Q1


def _interleave(block: np.ndarray) -> np.ndarray:
    """Per-axis block (k×k, derivative order) → full state ordered [n, e, ṅ, ė, (n̈, ë)]."""
    k = block.shape[0]
    out = np.zeros((2 * k, 2 * k))
    for ax in range(2):
        idx = np.arange(k) * 2 + ax
        out[np.ix_(idx, idx)] = block
    return out


def transition_matrix(model: str, dt: float) -> np.ndarray:
    """State transition ``F(dt)`` for ``"cv"`` (4×4) or ``"ca"`` (6×6)."""
    return _interleave(_axis_blocks(model, dt, 1.0)[0])


def process_noise(model: str, dt: float, q: float) -> np.ndarray:
    """Discrete process noise ``Q(dt)`` of the continuous white-noise model (see module docstring)."""
    return _interleave(_axis_blocks(model, dt, q)[1])


class KalmanTargetFilter:
    """Linear Kalman filter for one target; ``t`` is the time of the current state."""

    def __init__(self, config: TargetFilterConfig, t: float, position: np.ndarray, cov: np.ndarray):
        self.config = config
        n = config.state_dim
        self.H = np.zeros((2, n))
        self.H[0, 0] = self.H[1, 1] = 1.0
        self.initialize(t, position, cov)

    def initialize(self, t: float, position: np.ndarray, cov: np.ndarray) -> None:
        n = self.config.state_dim
        self.t = float(t)
        self.x = np.zeros(n)
        self.x[:2] = np.asarray(position, float)[:2]
        self.P = np.zeros((n, n))
        self.P[:2, :2] = np.asarray(cov, float)
        self.P[2, 2] = self.P[3, 3] = self.config.init_vel_sigma**2
        if n == 6:
            self.P[4, 4] = self.P[5, 5] = self.config.init_acc_sigma**2

    @property
    def q(self) -> float:
        return self.config.accel_psd if self.config.model == "cv" else self.config.jerk_psd

    def chi(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, tuple | None]:
        """Predicted to ``t``: position, velocity, acceleration (CA, else None), the state covariance
        (``[n, e, v_n, v_e(, a_n, a_e)]``) and ``None`` (no heading state)."""
        x, P = self.predicted(t)
        return x[:2].copy(), x[2:4].copy(), (x[4:6].copy() if x.size == 6 else None), P, None

    def predicted(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """State and covariance predicted to ``t >= self.t`` (pure; the filter is not changed)."""
        dt = float(t) - self.t
        if dt < 0.0:
            raise ValueError(f"cannot predict backwards: filter time {self.t}, requested {t}")
        if dt == 0.0:
            return self.x.copy(), self.P.copy()
        F = transition_matrix(self.config.model, dt)
        Q = process_noise(self.config.model, dt, self.q)
        return F @ self.x, F @ self.P @ F.T + Q

    def predict(self, t: float) -> None:
        """Propagate the state to ``t`` (prediction between detections)."""
        self.x, self.P = self.predicted(t)
        self.t = max(self.t, float(t))

    def innovation(self, t: float, z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Innovation ``ν``, its covariance ``S`` and ``d² = νᵀS⁻¹ν`` for a measurement at ``t``."""
        x, P = self.predicted(t)
        nu = np.asarray(z, float)[:2] - self.H @ x
        S = self.H @ P @ self.H.T + np.asarray(R, float)
        d2 = float(nu @ np.linalg.solve(S, nu))
        return nu, S, d2

    def update(self, t: float, z: np.ndarray, R: np.ndarray, gate: float = float("inf")) -> tuple[bool, float]:
        """Predict to ``t``, then update with ``z`` if ``d² <= gate``. Returns ``(accepted, d²)``.

        A rejected measurement leaves the state at the prediction (time advanced to ``t``).
        Joseph-form covariance update.
        """
        self.predict(t)
        R = np.asarray(R, float)
        nu = np.asarray(z, float)[:2] - self.H @ self.x
        S = self.H @ self.P @ self.H.T + R
        d2 = float(nu @ np.linalg.solve(S, nu))
        if not d2 <= gate:
            return False, d2
        K = np.linalg.solve(S, self.H @ self.P).T  # P Hᵀ S⁻¹ (S symmetric)
        self.x = self.x + K @ nu
        IKH = np.eye(self.x.size) - K @ self.H
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T
        self.P = 0.5 * (self.P + self.P.T)
        return True, d2


def _wrap_angle(a: float) -> float:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def ctrv_transition(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact CTRV motion of ``x = [n, e, ψ, s, ω]`` over ``dt`` and its Jacobian ``∂x₁/∂x`` (5×5)."""
    n, e, psi, sp, w = (float(v) for v in x)
    p1 = psi + w * dt
    c0, s0, c1, s1 = np.cos(psi), np.sin(psi), np.cos(p1), np.sin(p1)
    F = np.eye(5)
    F[2, 4] = dt
    if abs(w) > 1e-4:
        dn, de = sp / w * (s1 - s0), sp / w * (c0 - c1)
        F[0, 2], F[0, 3], F[0, 4] = sp / w * (c1 - c0), (s1 - s0) / w, sp * c1 * dt / w - sp * (s1 - s0) / w**2
        F[1, 2], F[1, 3], F[1, 4] = sp / w * (s1 - s0), (c0 - c1) / w, sp * s1 * dt / w - sp * (c0 - c1) / w**2
    else:  # second order in ω·dt
        h = 0.5 * dt * dt
        dn, de = sp * dt * c0 - sp * w * h * s0, sp * dt * s0 + sp * w * h * c0
        F[0, 2], F[0, 3], F[0, 4] = -sp * dt * s0 - sp * w * h * c0, dt * c0 - w * h * s0, -sp * h * s0
        F[1, 2], F[1, 3], F[1, 4] = sp * dt * c0 - sp * w * h * s0, dt * s0 + w * h * c0, sp * h * c0
    return np.array([n + dn, e + de, _wrap_angle(p1), sp, w]), F


def ctrv_process_noise(x: np.ndarray, dt: float, q_speed: float, q_turn: float) -> np.ndarray:
    """Discrete process noise of the CTRV model (module docstring), along the mid-step heading."""
    psi = float(x[2]) + 0.5 * float(x[4]) * dt
    u = np.array([np.cos(psi), np.sin(psi)])
    Q = np.zeros((5, 5))
    Q[:2, :2] = q_speed * dt**3 / 3.0 * np.outer(u, u)
    Q[:2, 3] = Q[3, :2] = q_speed * dt**2 / 2.0 * u
    Q[3, 3] = q_speed * dt
    Q[np.ix_([2, 4], [2, 4])] = q_turn * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
    return Q


class CtrvTargetFilter:
    """Extended Kalman filter on the CTRV model for one target (module docstring, ``"ctrv"``); the same
    interface as :class:`KalmanTargetFilter`. ``turning`` is False during the constant-velocity start,
    while ``x``/``P`` are the CV filter's ``[n, e, v_n, v_e]``."""

    INIT_TURN_SIGMA = 0.1  # rad/s: a ground vehicle's usual turn rates

    def __init__(self, config: TargetFilterConfig, t: float, position: np.ndarray, cov: np.ndarray):
        self.config = config
        self._cv_cfg = config.model_copy(update={"model": "cv"})
        self.H = np.zeros((2, 5))
        self.H[0, 0] = self.H[1, 1] = 1.0
        self.initialize(t, position, cov)

    def initialize(self, t: float, position: np.ndarray, cov: np.ndarray) -> None:
        self._cv = KalmanTargetFilter(self._cv_cfg, t, position, cov)
        self.turning = False
        self.t, self.x, self.P = self._cv.t, self._cv.x, self._cv.P

    def predicted(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """State and covariance predicted to ``t >= self.t`` (pure)."""
        if not self.turning:
            return self._cv.predicted(t)
        dt = float(t) - self.t
        if dt < 0.0:
            raise ValueError(f"cannot predict backwards: filter time {self.t}, requested {t}")
        if dt == 0.0:
            return self.x.copy(), self.P.copy()
        x1, F = ctrv_transition(self.x, dt)
        Q = ctrv_process_noise(self.x, dt, self.config.speed_accel_psd, self.config.turn_accel_psd)
        P1 = F @ self.P @ F.T + Q
        return x1, 0.5 * (P1 + P1.T)

    def predict(self, t: float) -> None:
        if not self.turning:
            self._cv.predict(t)
            self.t, self.x, self.P = self._cv.t, self._cv.x, self._cv.P
            return
        self.x, self.P = self.predicted(t)
        self.t = max(self.t, float(t))

    def innovation(self, t: float, z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        x, P = self.predicted(t)
        nu = np.asarray(z, float)[:2] - x[:2]
        S = P[:2, :2] + np.asarray(R, float)
        return nu, S, float(nu @ np.linalg.solve(S, nu))

    def update(self, t: float, z: np.ndarray, R: np.ndarray, gate: float = float("inf")) -> tuple[bool, float]:
        """Predict to ``t``, then update with ``z`` if ``d² <= gate`` (as :meth:`KalmanTargetFilter.update`)."""
        if not self.turning:
            ok, d2 = self._cv.update(t, z, R, gate)
            self.t, self.x, self.P = self._cv.t, self._cv.x, self._cv.P
            if ok:
                self._maybe_start_turning()
            return ok, d2
        self.predict(t)
        R = np.asarray(R, float)
        nu = np.asarray(z, float)[:2] - self.x[:2]
        S = self.P[:2, :2] + R
        d2 = float(nu @ np.linalg.solve(S, nu))
        if not d2 <= gate:
            return False, d2
        K = np.linalg.solve(S, self.H @ self.P).T
        x = self.x + K @ nu
        IKH = np.eye(5) - K @ self.H
        P = IKH @ self.P @ IKH.T + K @ R @ K.T
        x[2] = _wrap_angle(float(x[2]))
        if x[3] < 0.0:  # moving backwards along ψ is moving forwards along ψ + π
            x[2], x[3] = _wrap_angle(float(x[2]) + np.pi), -x[3]
            J = np.diag([1.0, 1.0, 1.0, -1.0, 1.0])
            P = J @ P @ J.T
        self.x, self.P = x, 0.5 * (P + P.T)
        return True, d2

    def _maybe_start_turning(self) -> None:
        x, P = self._cv.x, self._cv.P
        vn, ve = float(x[2]), float(x[3])
        sp = float(np.hypot(vn, ve))
        if sp <= 0.0 or sp < self.config.ctrv_start_sigmas * np.sqrt(max(float(np.trace(P[2:4, 2:4])), 0.0)):
            return
        J = np.zeros((5, 4))  # ∂[n, e, ψ, s, ω]/∂[n, e, v_n, v_e]
        J[0, 0] = J[1, 1] = 1.0
        J[2, 2], J[2, 3] = -ve / sp**2, vn / sp**2
        J[3, 2], J[3, 3] = vn / sp, ve / sp
        P5 = J @ P @ J.T
        P5[4, 4] = self.INIT_TURN_SIGMA**2
        self.x = np.array([x[0], x[1], np.arctan2(ve, vn), sp, 0.0])
        self.P = 0.5 * (P5 + P5.T)
        self.turning = True

    def chi(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, tuple | None]:
        """Predicted to ``t``: position, velocity ``s (cos ψ, sin ψ)``, ``None`` (no acceleration fed
        forward), the first-order 4×4 covariance of ``[n, e, v_n, v_e]`` and ``(ψ, ω, their 2×2
        covariance)`` (``None`` during the CV start)."""
        if not self.turning:
            return self._cv.chi(t)
        x, P = self.predicted(t)
        psi, sp = float(x[2]), float(x[3])
        c, s_ = np.cos(psi), np.sin(psi)
        J = np.zeros((4, 5))
        J[0, 0] = J[1, 1] = 1.0
        J[2, 2], J[2, 3] = -sp * s_, c
        J[3, 2], J[3, 3] = sp * c, s_
        P4 = J @ P @ J.T
        hc = P[np.ix_([2, 4], [2, 4])].copy()
        return x[:2].copy(), sp * np.array([c, s_]), None, 0.5 * (P4 + P4.T), (psi, float(x[4]), hc)


def imm_transition(dt: float, quiet_sojourn_s: float, manoeuvre_sojourn_s: float) -> np.ndarray:
    """Mode transition probabilities ``Π[i, j] = P(mode j at t + dt | mode i at t)`` of the IMM's
    two-state continuous-time Markov chain (mode 0 quiet, 1 manoeuvre; exit rates 1/sojourn), exact."""
    l0, l1 = 1.0 / quiet_sojourn_s, 1.0 / manoeuvre_sojourn_s
    f = 1.0 - np.exp(-(l0 + l1) * max(float(dt), 0.0))
    p01, p10 = l0 / (l0 + l1) * f, l1 / (l0 + l1) * f
    return np.array([[1.0 - p01, p01], [p10, 1.0 - p10]])


class ImmTargetFilter:
    """Interacting multiple models (Blom & Bar-Shalom 1988) for one target (module docstring, ``"imm"``):
    two constant-velocity Kalman filters on ``[n, e, v_n, v_e]``, a quiet one (``accel_psd``) and a
    manoeuvre one (``imm_manoeuvre_accel_psd``), with mode probabilities ``mu``. Each update: mixing
    (each model restarts from the mixture of both, weighted by ``Π(dt)`` and ``mu``), prediction, update,
    and ``mu`` ∝ the models' Gaussian innovation likelihoods. The estimate (``x``, ``P``) is the moment-matched
    mixture. The same interface as :class:`KalmanTargetFilter`; the gate is applied to the mixture's innovation."""

    def __init__(self, config: TargetFilterConfig, t: float, position: np.ndarray, cov: np.ndarray):
        self.config = config
        self.qs = (config.accel_psd, config.imm_manoeuvre_accel_psd)
        self.H = np.zeros((2, 4))
        self.H[0, 0] = self.H[1, 1] = 1.0
        self.initialize(t, position, cov)

    def initialize(self, t: float, position: np.ndarray, cov: np.ndarray) -> None:
        self.t = float(t)
        x = np.zeros(4)
        x[:2] = np.asarray(position, float)[:2]
        P = np.zeros((4, 4))
        P[:2, :2] = np.asarray(cov, float)
        P[2, 2] = P[3, 3] = self.config.init_vel_sigma**2
        self.xs, self.Ps = [x.copy(), x.copy()], [P.copy(), P.copy()]
        l0, l1 = 1.0 / self.config.imm_quiet_sojourn_s, 1.0 / self.config.imm_manoeuvre_sojourn_s
        self.mu = np.array([l1, l0]) / (l0 + l1)  # the chain's stationary distribution
        self.x, self.P = self._combine(self.xs, self.Ps, self.mu)

    @staticmethod
    def _combine(xs, Ps, mu) -> tuple[np.ndarray, np.ndarray]:
        x = mu[0] * xs[0] + mu[1] * xs[1]
        P = np.zeros((4, 4))
        for j in range(2):
            d = xs[j] - x
            P += mu[j] * (Ps[j] + np.outer(d, d))
        return x, 0.5 * (P + P.T)

    def _mix_predict(self, t: float):
        """Mixing and prediction to ``t``: the models' predicted states, covariances and ``mu`` (pure)."""
        dt = float(t) - self.t
        if dt < 0.0:
            raise ValueError(f"cannot predict backwards: filter time {self.t}, requested {t}")
        if dt == 0.0:
            return [x.copy() for x in self.xs], [P.copy() for P in self.Ps], self.mu.copy()
        Pi = imm_transition(dt, self.config.imm_quiet_sojourn_s, self.config.imm_manoeuvre_sojourn_s)
        c = Pi.T @ self.mu  # predicted mode probabilities
        F = transition_matrix("cv", dt)
        xs, Ps = [], []
        for j in range(2):
            w = Pi[:, j] * self.mu / c[j]  # P(mode i before | mode j after)
            x0, P0 = self._combine(self.xs, self.Ps, w)
            xs.append(F @ x0)
            P1 = F @ P0 @ F.T + process_noise("cv", dt, self.qs[j])
            Ps.append(0.5 * (P1 + P1.T))
        return xs, Ps, c

    def predicted(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The mixture's state and covariance predicted to ``t >= self.t`` (pure)."""
        xs, Ps, c = self._mix_predict(t)
        return self._combine(xs, Ps, c)

    def predict(self, t: float) -> None:
        if float(t) <= self.t:
            return
        self.xs, self.Ps, self.mu = self._mix_predict(t)
        self.t = float(t)
        self.x, self.P = self._combine(self.xs, self.Ps, self.mu)

    def innovation(self, t: float, z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        x, P = self.predicted(t)
        nu = np.asarray(z, float)[:2] - x[:2]
        S = P[:2, :2] + np.asarray(R, float)
        return nu, S, float(nu @ np.linalg.solve(S, nu))

    def update(self, t: float, z: np.ndarray, R: np.ndarray, gate: float = float("inf")) -> tuple[bool, float]:
        """Predict to ``t``, then update with ``z`` if the mixture's ``d² <= gate`` (as
        :meth:`KalmanTargetFilter.update`); each model by its own Kalman gain (Joseph form)."""
        self.predict(t)
        R = np.asarray(R, float)
        z = np.asarray(z, float)[:2]
        nu = z - self.x[:2]
        S = self.P[:2, :2] + R
        d2 = float(nu @ np.linalg.solve(S, nu))
        if not d2 <= gate:
            return False, d2
        logl = np.zeros(2)
        for j in range(2):
            x, P = self.xs[j], self.Ps[j]
            nj = z - x[:2]
            Sj = P[:2, :2] + R
            K = np.linalg.solve(Sj, P[:2, :]).T
            IKH = np.eye(4) - K @ self.H
            self.xs[j] = x + K @ nj
            Pj = IKH @ P @ IKH.T + K @ R @ K.T
            self.Ps[j] = 0.5 * (Pj + Pj.T)
            _, logdet = np.linalg.slogdet(2.0 * np.pi * Sj)
            logl[j] = -0.5 * (float(nj @ np.linalg.solve(Sj, nj)) + logdet)
        w = self.mu * np.exp(logl - logl.max())
        self.mu = np.clip(w / w.sum(), 1e-9, 1.0)
        self.mu /= self.mu.sum()
        self.x, self.P = self._combine(self.xs, self.Ps, self.mu)
        return True, d2

    def chi(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, tuple | None]:
        """Predicted to ``t``: the mixture's position, velocity, ``None``, its 4×4 covariance, ``None``."""
        x, P = self.predicted(t)
        return x[:2].copy(), x[2:4].copy(), None, P, None


def make_filter(config: TargetFilterConfig, t: float, position: np.ndarray, cov: np.ndarray):
    """The per-target filter of ``config.model``: :class:`CtrvTargetFilter`, :class:`ImmTargetFilter` or
    :class:`KalmanTargetFilter`."""
    if config.model == "ctrv":
        return CtrvTargetFilter(config, t, position, cov)
    if config.model == "imm":
        return ImmTargetFilter(config, t, position, cov)
    return KalmanTargetFilter(config, t, position, cov)


@dataclass
class _Track:
    target_id: Hashable
    kf: KalmanTargetFilter | CtrvTargetFilter | ImmTargetFilter
    created_t: float
    last_update_t: float
    hit_times: deque = field(default_factory=deque)
    confirmed: bool = False
    n_updates: int = 0
    consecutive_rejections: int = 0
    rejected: int = 0
    rejected_by_source: dict = field(default_factory=lambda: defaultdict(int))
    stale: int = 0
    reinit: int = 0
    auto: bool = False  # started by an unlabelled measurement (an automatic id)


class TargetTracker:
    """Several targets, one :class:`KalmanTargetFilter` each, fed by measurements from many sources.

    Typical loop (20 Hz)::

        for m in measurements_received: tracker.add(m)
        tracker.step(t_now)                  # process buffered measurements, drop lost tracks
        chi = tracker.estimates(t_now)       # {target_id: TargetEstimate predicted to t_now}
    """

    def __init__(self, config: TargetFilterConfig | None = None):
        self.config = config or TargetFilterConfig()
        self._gate = self.config.gate_threshold  # chi2.ppf once, not per measurement
        self.tracks: dict[Hashable, _Track] = {}
        self._buffer: list = []
        self._seq = itertools.count()
        self._auto_ids = itertools.count(self.config.auto_id_start)
        self.rejected_by_target: dict[Hashable, int] = defaultdict(int)
        self.rejected_by_source: dict[Hashable, int] = defaultdict(int)
        self.stale_by_target: dict[Hashable, int] = defaultdict(int)
        self.stale_by_source: dict[Hashable, int] = defaultdict(int)
        self.accepted_by_source: dict[Hashable, int] = defaultdict(int)
        self.lost: list[tuple[Hashable, float]] = []  # (target_id, time dropped)
        self.reinit_by_target: dict[Hashable, int] = defaultdict(int)
        self.merged: list[tuple[Hashable, Hashable, float]] = []  # (kept, dropped, time) duplicate tracks merged

    # ------------------------------------------------------------------ ingestion
    def add(self, m: Measurement) -> None:
        """Queue a measurement (processed in time order by :meth:`step`)."""
        heapq.heappush(self._buffer, (float(m.t), next(self._seq), m))

    def update(self, m: Measurement) -> None:
        """Queue ``m`` and process everything up to ``m.t`` (convenience when ``reorder_buffer_s = 0``)."""
        self.add(m)
        self.step(m.t, drop_lost=False)

    def step(self, t_now: float, drop_lost: bool = True) -> None:
        """Process buffered measurements older than ``t_now − reorder_buffer_s``; then drop lost tracks."""
        release = float(t_now) - self.config.reorder_buffer_s
        processed = False
        while self._buffer and self._buffer[0][0] <= release:
            _, _, m = heapq.heappop(self._buffer)
            self._process(m)
            processed = True
        if processed and self.config.min_separation_m > 0.0 and len(self.tracks) >= 2:
            self._merge_duplicates()
        if drop_lost:
            for tid in [k for k, tr in self.tracks.items() if t_now - tr.last_update_t > self.config.loss_timeout_s]:
                del self.tracks[tid]
                self.lost.append((tid, float(t_now)))

    def _associate(self, m: Measurement) -> Hashable | None:
        best, best_d2 = None, self._gate
        for tid, tr in self.tracks.items():
            if m.t < tr.kf.t:
                continue
            _, _, d2 = tr.kf.innovation(m.t, m.position, m.cov)
            if d2 <= best_d2:
                best, best_d2 = tid, d2
        return best

    def _too_close(self, m: Measurement) -> Hashable | None:
        """The live track whose prediction at ``m.t`` is nearest to ``m`` within ``min_separation_m``."""
        best, best_d = None, self.config.min_separation_m
        for tid, tr in self.tracks.items():
            if m.t < tr.kf.t:
                continue
            x, _ = tr.kf.predicted(m.t)
            d = float(np.hypot(*(np.asarray(m.position, float)[:2] - x[:2])))
            if d <= best_d:
                best, best_d = tid, d
        return best

    def _merge_duplicates(self) -> None:
        """Two live tracks within ``min_separation_m`` of each other are one target: keep the one with
        more accepted updates (tie: the older), drop the other (module docstring)."""
        sep = self.config.min_separation_m
        while True:
            items = list(self.tracks.items())
            pair = None
            for a in range(len(items)):
                for b in range(a + 1, len(items)):
                    ta, tb = items[a][1], items[b][1]
                    if not (ta.auto or tb.auto):
                        continue  # two labelled tracks: the labels say they are two targets
                    if float(np.hypot(*(ta.kf.x[:2] - tb.kf.x[:2]))) > sep + 1.0:
                        continue  # far apart (1 m of slack for the time between the two filters)
                    tt = max(ta.kf.t, tb.kf.t)
                    if float(np.hypot(*(ta.kf.predicted(tt)[0][:2] - tb.kf.predicted(tt)[0][:2]))) <= sep:
                        pair = (items[a], items[b])
                        break
                if pair is not None:
                    break
            if pair is None:
                return
            (ia, ta), (ib, tb) = pair
            keep_a = (not ta.auto, ta.n_updates, -ta.created_t) >= (not tb.auto, tb.n_updates, -tb.created_t)
            ik, idr = (ia, ib) if keep_a else (ib, ia)
            del self.tracks[idr]
            self.merged.append((ik, idr, float(max(ta.kf.t, tb.kf.t))))

    def _process(self, m: Measurement) -> None:
        cfg = self.config
        tid = m.target_id
        if tid is None:
            tid = self._associate(m)
            if tid is None and cfg.min_separation_m > 0.0:
                near = self._too_close(m)
                if near is not None:  # the same target, just outside its gate: a rejection, not a new track
                    self._reject(self.tracks[near], m)
                    return
            if tid is None:
                if not cfg.spawn_unassociated:
                    return
                tid = next(self._auto_ids)
        tr = self.tracks.get(tid)
        if tr is None:
            kf = make_filter(cfg, m.t, m.position, m.cov)
            tr = _Track(tid, kf, created_t=float(m.t), last_update_t=float(m.t), auto=m.target_id is None)
            self.tracks[tid] = tr
            self._hit(tr, m)
            return
        if m.t < tr.kf.t:
            tr.stale += 1
            self.stale_by_target[tid] += 1
            self.stale_by_source[m.source_id] += 1
            return
        accepted, _ = tr.kf.update(m.t, m.position, m.cov, gate=self._gate)
        if accepted:
            self._hit(tr, m)
            return
        self._reject(tr, m)

    def _reject(self, tr: _Track, m: Measurement) -> None:
        """Count ``m`` as an outlier of ``tr``; re-initialize ``tr`` at it after too many in a row."""
        cfg, tid = self.config, tr.target_id
        tr.kf.predict(max(tr.kf.t, float(m.t)))
        tr.rejected += 1
        tr.consecutive_rejections += 1
        tr.rejected_by_source[m.source_id] += 1
        self.rejected_by_target[tid] += 1
        self.rejected_by_source[m.source_id] += 1
        if cfg.max_consecutive_rejections and tr.consecutive_rejections >= cfg.max_consecutive_rejections:
            tr.kf.initialize(m.t, m.position, m.cov)
            tr.reinit += 1
            self.reinit_by_target[tid] += 1
            self._hit(tr, m)

    def _hit(self, tr: _Track, m: Measurement) -> None:
        tr.n_updates += 1
        tr.consecutive_rejections = 0
        tr.last_update_t = max(tr.last_update_t, float(m.t))
        self.accepted_by_source[m.source_id] += 1
        tr.hit_times.append(float(m.t))
        while tr.hit_times and tr.hit_times[0] < m.t - self.config.confirm_window_s:
            tr.hit_times.popleft()
        if len(tr.hit_times) >= self.config.confirm_hits:
            tr.confirmed = True

    # ------------------------------------------------------------------ output
    def estimate(self, target_id: Hashable, t: float | None = None) -> TargetEstimate | None:
        """χ of one track, predicted to ``t`` (default: the filter's own time); ``None`` if no such track."""
        tr = self.tracks.get(target_id)
        if tr is None:
            return None
        return self._estimate(target_id, tr, t)

    def _estimate(self, target_id: Hashable, tr: _Track, t: float | None) -> TargetEstimate:
        tt = tr.kf.t if t is None else max(float(t), tr.kf.t)
        pos, vel, acc, P, head = tr.kf.chi(tt)
        psi, w, hc = head if head is not None else (None, None, None)
        return TargetEstimate(target_id, tt, pos, vel, acc, P, tr.confirmed, tr.n_updates, tr.last_update_t, psi, w, hc)

    def estimates(self, t: float | None = None, include_tentative: bool = False) -> dict[Hashable, TargetEstimate]:
        """χ of every (confirmed) live track, predicted to ``t``."""
        out = {}
        for tid, tr in self.tracks.items():
            if tr.confirmed or include_tentative:
                out[tid] = self._estimate(tid, tr, t)
        return out

    def counters(self) -> dict[str, dict | list]:
        """Outlier / stale / accepted counts per target and per source, re-initializations, lost tracks."""
        return {
            "rejected_by_target": dict(self.rejected_by_target),
            "rejected_by_source": dict(self.rejected_by_source),
            "stale_by_target": dict(self.stale_by_target),
            "stale_by_source": dict(self.stale_by_source),
            "accepted_by_source": dict(self.accepted_by_source),
            "reinit_by_target": dict(self.reinit_by_target),
            "lost": list(self.lost),
            "merged": list(self.merged),
        }
