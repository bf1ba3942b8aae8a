"""Gain design for the consensus law (Theorems 1–2, corrected; docs/design.md §3.4).

Per horizontal axis ``M1 = [[0, 1], [0, 0]]``, ``M2 = [0, 1]ᵀ``. The condition the proof (Eqs. 31–34)
actually uses is::

    M1 P + P M1ᵀ − M2 M2ᵀ + η P < 0,   P > 0,   μ = −τ M2ᵀ P⁻¹,   τ > 1/(2φ),
    φ = λ_min((L_f + L_fᵀ)/2) > 0

(the paper prints the inequality with ``>``; with it the feasible P gives ``k_p = 0``). It is solved
through the equivalent Riccati equation: with ``A = M1 + η/2 I``, the stabilizing solution X of
``Aᵀ X + X A − X M2 M2ᵀ X + Q = 0`` (Q = I) gives ``P = X⁻¹``, and then
``A P + P Aᵀ − M2 M2ᵀ = −P Q P < 0``, i.e. the LMI holds strictly. The result is verified: every
eigenvalue of ``I⊗M1 + L_f⊗M2 μ`` must have real part ≤ −η/2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solve_continuous_are

M1 = np.array([[0.0, 1.0], [0.0, 0.0]])
M2 = np.array([[0.0], [1.0]])


class GainDesignError(ValueError):
    """The gain-design problem is infeasible for this topology / η."""


@dataclass(frozen=True)
class GainDesign:
    kp: float
    kv: float
    tau: float
    phi: float
    eta: float
    P: np.ndarray = field(repr=False)
    eigenvalues: np.ndarray = field(repr=False)
    method: str = "theorem2"  # or "eigenvalue" (fallback when φ ≤ 0)

    @property
    def mu(self) -> np.ndarray:
        return np.array([self.kp, self.kv])

    @property
    def slowest(self) -> float:
        """Largest real part among the closed-loop eigenvalues."""
        return float(self.eigenvalues.real.max())


def closed_loop_matrix(Lf: np.ndarray, kp: float, kv: float) -> np.ndarray:
    """``I⊗M1 + L_f⊗M2 μ`` — the per-axis closed-loop matrix of the formation error (Eq. 20)."""
    n = len(Lf)
    mu = np.array([[kp, kv]])
    return np.kron(np.eye(n), M1) + np.kron(Lf, M2 @ mu)


def algebraic_connectivity(Lf: np.ndarray) -> float:
    """``φ = λ_min((L_f + L_fᵀ)/2)``."""
    return float(np.linalg.eigvalsh(0.5 * (Lf + Lf.T)).min())


_DESIGNS: dict[tuple, GainDesign] = {}  # design_gains' results by (L_f bytes, shape, η, τ, margin)
_DESIGNS_MAX = 1024


def design_gains(Lf: np.ndarray, eta: float = 1.0, tau: float | None = None, tau_margin: float = 1.2) -> GainDesign:
    """:func:`_design_gains`, remembered by its exact inputs: a swarm of many groups with the same
    topology (5,000 rings of 20) designs once, not once per group (and again in the scenario check)."""
    L = np.ascontiguousarray(Lf, dtype=float)
    key = (L.tobytes(), L.shape, float(eta), None if tau is None else float(tau), float(tau_margin))
    d = _DESIGNS.get(key)
    if d is None:
        d = _design_gains(L, eta, tau, tau_margin)
        d.P.setflags(write=False)  # shared between the callers that ask for the same design
        d.eigenvalues.setflags(write=False)
        if len(_DESIGNS) >= _DESIGNS_MAX:
            _DESIGNS.clear()
        _DESIGNS[key] = d
    return d


def _design_gains(Lf: np.ndarray, eta: float = 1.0, tau: float | None = None, tau_margin: float = 1.2) -> GainDesign:
    """Solve the corrected Theorem-2 condition for μ = [k_p, k_v] and verify the decay rate η/2.

    ``tau`` defaults to ``tau_margin / (2 φ)`` (1.2 times the bound). When ``φ ≤ 0`` (possible for
    directed graphs that do have a spanning tree, e.g. a star pinned at its hub) Theorem 2 is silent;
    then the same Riccati gain is scaled with ``τ = margin / (2 min Re λ(L_f))`` (the per-mode
    condition of the eigen-decomposition, ``method = "eigenvalue"``), increased until the
    eigenvalue check passes. Raises :class:`GainDesignError` with the reason when L_f has an
    eigenvalue with non-positive real part (no spanning tree), τ ≤ 1/(2φ), η ≤ 0, or the
    verification fails.
    """
    Lf = np.asarray(Lf, dtype=float)
    if eta <= 0:
        raise GainDesignError(f"eta must be > 0 (decay rate), got {eta}")
    lam = np.linalg.eigvals(Lf)
    if lam.real.min() <= 1e-12:
        raise GainDesignError(
            f"L_f has an eigenvalue with real part {lam.real.min():.3g} <= 0: the target-rooted graph has no spanning tree"
        )
    phi = algebraic_connectivity(Lf)
    A = M1 + 0.5 * eta * np.eye(2)
    X = solve_continuous_are(A, M2, np.eye(2), np.eye(1))
    P = np.linalg.inv(X)
    lmi = M1 @ P + P @ M1.T - M2 @ M2.T + eta * P
    if np.linalg.eigvalsh(0.5 * (lmi + lmi.T)).max() >= 0 or np.linalg.eigvalsh(P).min() <= 0:
        raise GainDesignError("Riccati solution does not satisfy the LMI (numerical failure)")
    method = "theorem2"
    if phi > 1e-12:
        bound = 1.0 / (2.0 * phi)
        if tau is None:
            tau = tau_margin * bound
        if tau <= bound:
            raise GainDesignError(f"tau = {tau:.4g} must exceed 1/(2 phi) = {bound:.4g}")
        taus = [tau]
    else:
        method = "eigenvalue"
        t0 = tau if tau is not None else tau_margin / (2.0 * lam.real.min())
        taus = [t0 * 1.5**k for k in range(12)]
    for tau_k in taus:
        mu = -tau_k * (M2.T @ X)
        kp, kv = float(mu[0, 0]), float(mu[0, 1])
        eig = np.linalg.eigvals(closed_loop_matrix(Lf, kp, kv))
        if eig.real.max() <= -0.5 * eta + 1e-9:
            return GainDesign(kp=kp, kv=kv, tau=float(tau_k), phi=phi, eta=float(eta), P=P, eigenvalues=eig, method=method)
    raise GainDesignError(
        f"verification failed: slowest closed-loop mode {eig.real.max():.4g} > -eta/2 = {-0.5 * eta:.4g} (method {method})"
    )
