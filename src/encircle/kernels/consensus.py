"""Numba kernel for Eq. 12 on the edge list and the rest of ``nominal_command`` (docs/design.md §3.3).

The neighbour state of edge e is ``table[src[e]]``: with the arrays of a
:class:`~encircle.control.law.ConsensusEdges` (one row per edge) ``src = arange(E)``; in the
simulator with a perfect transport the tables are the swarm's own arrays and ``src`` the edge
sources, which saves the gathers.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, nogil=True)
def consensus_kernel(
    own_pos,
    own_vel,
    own_rho_p,
    own_rho_v,
    own_rho_a,
    kp,
    kv,
    g,
    chi_p,
    chi_v,
    recv,
    src,
    w,
    nb_pos,
    nb_vel,
    nb_rho_p,
    nb_rho_v,
    chi_a,
    use_chi_a,
):
    """Same as :func:`encircle.control.consensus.consensus_accel` (z column 0)."""
    M = own_pos.shape[0]
    sp = np.zeros((M, 2))
    sv = np.zeros((M, 2))
    for e in range(recv.shape[0]):
        r = recv[e]
        j = src[e]
        we = w[e]
        for a in range(2):
            dp = (own_pos[r, a] - own_rho_p[r, a]) - (nb_pos[j, a] - nb_rho_p[j, a])
            dv = (own_vel[r, a] - own_rho_v[r, a]) - (nb_vel[j, a] - nb_rho_v[j, a])
            sp[r, a] += we * dp
            sv[r, a] += we * dv
    u = np.zeros((M, 3))
    for i in range(M):
        for a in range(2):
            ep = own_pos[i, a] - own_rho_p[i, a]
            ev = own_vel[i, a] - own_rho_v[i, a]
            s_p = sp[i, a] + g[i] * (ep - chi_p[i, a])
            s_v = sv[i, a] + g[i] * (ev - chi_v[i, a])
            u[i, a] = kp[i] * s_p + kv[i] * s_v + own_rho_a[i, a]
            if use_chi_a:
                u[i, a] += chi_a[i, a]
    return u


@njit(cache=True, nogil=True)
def nominal_kernel(
    gamma1,
    alt_kp,
    alt_kv,
    hold_kp,
    hold_kv,
    pos,
    vel,
    z_ref,
    hunter,
    kp,
    kv,
    pin,
    rho_p,
    rho_v,
    rho_a,
    chi_p,
    chi_v,
    chi_a,
    use_chi_a,
    recv,
    src,
    w,
    nb_pos,
    nb_vel,
    nb_rho_p,
    nb_rho_v,
    hold_pos,
    hold_vel,
    use_hold_vel,
):
    """Same as :func:`encircle.control.law.nominal_command`."""
    u = consensus_kernel(
        pos,
        vel,
        rho_p,
        rho_v,
        rho_a,
        kp,
        kv,
        pin,
        chi_p,
        chi_v,
        recv,
        src,
        w,
        nb_pos,
        nb_vel,
        nb_rho_p,
        nb_rho_v,
        chi_a,
        use_chi_a,
    )
    M = pos.shape[0]
    for i in range(M):
        if not hunter[i]:
            for a in range(2):
                rv = hold_vel[i, a] if use_hold_vel else 0.0
                u[i, a] = hold_kp * (pos[i, a] - hold_pos[i, a]) + hold_kv * (vel[i, a] - rv)
        u[i, 2] = alt_kp * (pos[i, 2] - z_ref[i]) + alt_kv * vel[i, 2]
        for a in range(3):
            u[i, a] = gamma1 * u[i, a]
    return u


@njit(cache=True, nogil=True)
def receiver_rows(recv, n):
    """The edges grouped by receiver, each receiver's in their original order (a stable counting sort):
    ``(first (n + 1,), edges (E,))``, receiver i's edges being ``edges[first[i]:first[i + 1]]``."""
    first = np.zeros(n + 1, dtype=np.int64)
    for e in range(recv.shape[0]):
        first[recv[e] + 1] += 1
    for i in range(n):
        first[i + 1] += first[i]
    fill = first[:n].copy()
    edges = np.empty(recv.shape[0], dtype=np.int64)
    for e in range(recv.shape[0]):
        r = recv[e]
        edges[fill[r]] = e
        fill[r] += 1
    return first, edges


@njit(cache=True, parallel=True, nogil=True)
def nominal_kernel_parallel(
    gamma1,
    alt_kp,
    alt_kv,
    hold_kp,
    hold_kv,
    pos,
    vel,
    z_ref,
    hunter,
    kp,
    kv,
    pin,
    rho_p,
    rho_v,
    rho_a,
    chi_p,
    chi_v,
    chi_a,
    use_chi_a,
    recv,
    src,
    w,
    nb_pos,
    nb_vel,
    nb_rho_p,
    nb_rho_v,
    hold_pos,
    hold_vel,
    use_hold_vel,
):
    """:func:`nominal_kernel` with the agents spread over numba's threads (``prange``): each agent sums
    its own received edges, in the edge list's order (:func:`receiver_rows`), so every sum is formed in the
    same order as the single-thread scatter over edges — the same numbers, bit for bit."""
    M = pos.shape[0]
    first, order = receiver_rows(recv, M)
    u = np.empty((M, 3))  # every element written below (np.zeros would be a parallel region of its own)
    for i in prange(M):
        for a in range(2):
            spa = 0.0
            sva = 0.0
            for q in range(first[i], first[i + 1]):
                e = order[q]
                j = src[e]
                we = w[e]
                dp = (pos[i, a] - rho_p[i, a]) - (nb_pos[j, a] - nb_rho_p[j, a])
                dv = (vel[i, a] - rho_v[i, a]) - (nb_vel[j, a] - nb_rho_v[j, a])
                spa += we * dp
                sva += we * dv
            ep = pos[i, a] - rho_p[i, a]
            ev = vel[i, a] - rho_v[i, a]
            s_p = spa + pin[i] * (ep - chi_p[i, a])
            s_v = sva + pin[i] * (ev - chi_v[i, a])
            ua = kp[i] * s_p + kv[i] * s_v + rho_a[i, a]
            if use_chi_a:
                ua += chi_a[i, a]
            if not hunter[i]:
                rv = hold_vel[i, a] if use_hold_vel else 0.0
                ua = hold_kp * (pos[i, a] - hold_pos[i, a]) + hold_kv * (vel[i, a] - rv)
            u[i, a] = gamma1 * ua
        u[i, 2] = gamma1 * (alt_kp * (pos[i, 2] - z_ref[i]) + alt_kv * vel[i, 2])
    return u
