"""Consensus formation tracking (paper Eq. 12; DESIGN §3.3) and the altitude hold.

Per horizontal axis, with ``e_i = ϑ_i − ϱ_i`` (agent state minus its formation offset)::

    u_i^t = μ Σ_j w_ij (e_i − e_j) + μ g_i (e_i − χ) + ϱ̇_iv   [+ a_T, optional feed-forward]

``μ = [k_p, k_v]`` (both negative) acts on ``[position, velocity]``. The law is evaluated on an edge
list: for each edge the neighbour state *as the receiver has it* (simulator or MQTT), so the same
function serves one agent and a whole swarm. Only the first two (horizontal) axes are produced;
altitude is held separately by :func:`altitude_hold`.
"""

from __future__ import annotations

import numpy as np


def consensus_accel(
    own_pos: np.ndarray,
    own_vel: np.ndarray,
    own_rho_p: np.ndarray,
    own_rho_v: np.ndarray,
    own_rho_a: np.ndarray,
    kp: np.ndarray,
    kv: np.ndarray,
    g: np.ndarray,
    chi_p: np.ndarray,
    chi_v: np.ndarray,
    recv: np.ndarray,
    w: np.ndarray,
    nb_pos: np.ndarray,
    nb_vel: np.ndarray,
    nb_rho_p: np.ndarray,
    nb_rho_v: np.ndarray,
    chi_a: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. 12 for M receivers. Returns ``(M, 3)`` with a zero z column.

    ``own_*`` are ``(M, 3)``; ``kp, kv, g`` are ``(M,)``; ``chi_p, chi_v`` the target state each
    receiver uses ``(M, 3)``. Edge arrays: ``recv (E,)`` (receiver row), ``w (E,)``, and the
    neighbour's position/velocity and formation offsets ``(E, 3)``. ``chi_a`` (optional, ``(M, 3)``)
    feeds the target's acceleration forward.
    """
    M = len(own_pos)
    ep = own_pos[:, :2] - own_rho_p[:, :2]
    ev = own_vel[:, :2] - own_rho_v[:, :2]
    sp = np.zeros((M, 2))
    sv = np.zeros((M, 2))
    if len(recv):
        dp = ep[recv] - (nb_pos[:, :2] - nb_rho_p[:, :2])
        dv = ev[recv] - (nb_vel[:, :2] - nb_rho_v[:, :2])
        np.add.at(sp, recv, w[:, None] * dp)
        np.add.at(sv, recv, w[:, None] * dv)
    sp += g[:, None] * (ep - chi_p[:, :2])
    sv += g[:, None] * (ev - chi_v[:, :2])
    u = np.zeros((M, 3))
    u[:, :2] = kp[:, None] * sp + kv[:, None] * sv + own_rho_a[:, :2]
    if chi_a is not None:
        u[:, :2] += chi_a[:, :2]
    return u


def altitude_hold(z: np.ndarray, vz: np.ndarray, z_ref: np.ndarray, kp: float, kv: float) -> np.ndarray:
    """Vertical acceleration ``k_p (z − z_ref) + k_v v_z`` (gains negative), shape ``(M,)``.

    The paper does not give the altitude loop; the hunters hold their altitude set-points (DESIGN §3.3).
    """
    return kp * (z - z_ref) + kv * vz
