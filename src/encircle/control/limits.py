"""Command limits applied to the combined command of Eq. 35 (DESIGN §3.3)."""

from __future__ import annotations

import numpy as np


def clip_norm(x: np.ndarray, max_norm: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scale rows of ``x (N, k)`` to norm ≤ ``max_norm``; returns (clipped, mask of clipped rows)."""
    n = np.linalg.norm(x, axis=1)
    over = n > max_norm
    out = x.copy()
    if np.any(over):
        m = np.broadcast_to(max_norm, n.shape)
        out[over] *= (m[over] / n[over])[:, None]
    return out, over


def speed_capped_accel(U: np.ndarray, vel: np.ndarray, T: float, v_max: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Limit U so the horizontal speed after one control period ``T`` stays ≤ ``v_max``.

    The velocity the command would reach, ``v + U T``, is projected onto the speed ball and U is
    recomputed from it. ``v_max = None`` lifts the cap (tracking phase in the paper). The vertical
    axis is left to the altitude loop.
    """
    if v_max is None:
        return U, np.zeros(len(U), dtype=bool)
    v_next = vel[:, :2] + U[:, :2] * T
    capped, over = clip_norm(v_next, v_max)
    out = U.copy()
    out[over, :2] = (capped[over] - vel[over, :2]) / T
    return out, over


def combine(u_track: np.ndarray, u_avoid: np.ndarray, gamma1: float, gamma2: float) -> np.ndarray:
    """Eq. 35: ``U_i = γ1 u_i^t + γ2 Σ_j u_ij^c``."""
    return gamma1 * u_track + gamma2 * u_avoid
