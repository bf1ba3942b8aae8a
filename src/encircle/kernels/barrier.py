"""Numba kernel of the braking-barrier safety layer's row stage (docs/design.md §3.2, §6): candidate-pair
search, row building and the test of each row, in one pass over the spatial hash.

:func:`barrier_rows_kernel` does for a whole swarm what :meth:`BrakingBarrier.swarm
<encircle.control.safety.barrier.BrakingBarrier.swarm>` does in numpy (k-d tree or hash pairs within the
speed range, :func:`~encircle.control.safety.barrier.barrier_rows` for both agents of a pair, the test
``n · û ≥ b``): every unordered pair within ``radius`` is visited once (the hash of
:func:`encircle.kernels.hooke.build_cell_hash`, cells of side ``radius``: 27 lookups), kept iff it lies
within its own barrier range, and gives both agents their row from one evaluation (``n_ji = −n_ij``,
the same ``b``: every term of ``b`` is symmetric in the pair). It returns only the rows of the agents that violate at least
one of theirs, grouped by agent (the input of :func:`~encircle.control.safety.project.project_agents`),
with the number of rows built and the smallest ``h``. The numpy path stays the reference (tests hold
the commands equal to 1e-9 on random dense states).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from encircle.control.avoidance import coincident_direction
from encircle.kernels.hooke import _key, _row_stride, build_cell_hash

_coincident_direction = njit(cache=True, inline="always")(coincident_direction)


@njit(cache=True, inline="always")
def _row(dx, dy, dz, wx, wy, wz, id_sign, Rs, a_brake, lag, a_lag, gamma, min_gap, out):
    """One pair's row for the agent with ``Δp = (dx, dy, dz)``, ``Δv = (wx, wy, wz)`` and ``id_sign =
    sign(id_self − id_other)``: ``n`` into ``out``, returns ``(b, h)`` —
    :func:`encircle.control.safety.barrier.barrier_rows`, the same operations."""
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    if d == 0.0:  # the Hooke filter's coincident rule (the barrier's n is its direction for Δv, sign(id_i − id_j))
        nx, ny, nz, resolved = _coincident_direction(wx, wy, wz, math.sqrt(wx * wx + wy * wy + wz * wz), id_sign)
        if not resolved:
            nx, ny, nz = 1.0, 0.0, 0.0
        out[0], out[1], out[2] = nx, ny, nz
    ds = max(d, 1e-9)
    if d != 0.0:
        out[0], out[1], out[2] = dx / ds, dy / ds, dz / ds
    ddot = out[0] * wx + out[1] * wy + out[2] * wz
    t, ac = lag, a_lag
    g = d + ddot * t - 0.5 * ac * t * t - Rs
    ddot_l = ddot - ac * t
    root = math.sqrt(4.0 * a_brake * max(g, min_gap))
    if g < min_gap:
        k = math.sqrt(4.0 * a_brake / min_gap)
        phi, dphi = g * k, k
    else:
        phi, dphi = root, 2.0 * a_brake / root
    h = phi + ddot_l
    curv = 0.0 if d == 0.0 else ((wx * wx + wy * wy + wz * wz) - ddot * ddot) / ds
    lb = (-gamma * h - dphi * ddot) / (1.0 + lag * dphi) - curv
    return 0.5 * lb, h


@njit(cache=True, inline="always")
def _range(w, Rs, a_brake, lag, period, a_lag):
    """:func:`encircle.control.safety.barrier.barrier_range`."""
    t, ac = lag, a_lag
    wl = w + ac * t
    return Rs + w * (lag + period) + 0.5 * ac * t * t + wl * wl / (4.0 * a_brake)


@njit(cache=True)
def barrier_rows_kernel(pos, vel, u, radius, Rs, a_brake, lag, period, a_max, a_lag, gamma, min_gap, tol):
    """Rows of the agents that need the projection: ``(active (A,), offsets (A+1,), n (K, 3), b (K,),
    rows built, min h)`` (module docstring). ``radius``: the search radius of
    :meth:`~encircle.control.safety.barrier.BrakingBarrier.swarm` (the range at the fastest pair)."""
    N = pos.shape[0]
    speed = np.empty(N)
    for i in range(N):
        speed[i] = math.sqrt(vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2)
    order, cells, start, T = build_cell_hash(pos, radius)
    mask = np.int64(T - 1)
    my = _row_stride(T)
    r2 = radius * radius
    cap = 4 * N + 16
    pi = np.empty(cap, dtype=np.int64)
    pj = np.empty(cap, dtype=np.int64)
    pn = np.empty((cap, 3))
    pb = np.empty(cap)
    bad = np.zeros(N, dtype=np.bool_)
    cnt = np.zeros(N, dtype=np.int64)
    nb = np.empty(3)
    ps = np.empty((N, 3))  # positions and speeds in the hash's order: the candidate test reads them in sequence
    vs = np.empty(N)
    for s in range(N):
        q = order[s]
        ps[s, 0], ps[s, 1], ps[s, 2] = pos[q, 0], pos[q, 1], pos[q, 2]
        vs[s] = speed[q]
    w0 = 2.0 * a_max * period
    P = 0
    min_h = np.inf
    for s in range(N):
        i = order[s]
        cx, cy, cz = cells[s, 0], cells[s, 1], cells[s, 2]
        px, py, pz, si = ps[s, 0], ps[s, 1], ps[s, 2], vs[s]
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                for oz in range(-1, 2):
                    qx, qy, qz = cx + ox, cy + oy, cz + oz
                    k = _key(qx, qy, qz, my, mask)
                    b0 = max(start[k], s + 1)
                    for t in range(b0, start[k + 1]):
                        if cells[t, 0] != qx or cells[t, 1] != qy or cells[t, 2] != qz:
                            continue
                        ex, ey, ez = px - ps[t, 0], py - ps[t, 1], pz - ps[t, 2]
                        d2 = ex * ex + ey * ey + ez * ez  # the same value for (a, c) below: (−x)² = x²
                        if d2 > r2:
                            continue
                        if math.sqrt(d2) > _range(si + vs[t] + w0, Rs, a_brake, lag, period, a_lag):
                            continue
                        j = order[t]
                        a, c = min(i, j), max(i, j)  # the numpy path's pair (a, c), a < c
                        dx = pos[a, 0] - pos[c, 0]
                        dy = pos[a, 1] - pos[c, 1]
                        dz = pos[a, 2] - pos[c, 2]
                        wx = vel[a, 0] - vel[c, 0]
                        wy = vel[a, 1] - vel[c, 1]
                        wz = vel[a, 2] - vel[c, 2]
                        # a < c: sign(id_a − id_c) = −1; c's row is n_c = −n with the same b (every term of b is
                        # symmetric in the pair), so one evaluation gives both
                        b, h = _row(dx, dy, dz, wx, wy, wz, -1, Rs, a_brake, lag, a_lag, gamma, min_gap, nb)
                        min_h = min(min_h, h)
                        if P == cap:
                            cap *= 2
                            pi2 = np.empty(cap, dtype=np.int64)
                            pj2 = np.empty(cap, dtype=np.int64)
                            pn2 = np.empty((cap, 3))
                            pb2 = np.empty(cap)
                            pi2[:P] = pi[:P]
                            pj2[:P] = pj[:P]
                            pn2[:P] = pn[:P]
                            pb2[:P] = pb[:P]
                            pi, pj, pn, pb = pi2, pj2, pn2, pb2
                        pi[P], pj[P], pb[P] = a, c, b
                        pn[P, 0], pn[P, 1], pn[P, 2] = nb[0], nb[1], nb[2]
                        P += 1
                        cnt[a] += 1
                        cnt[c] += 1
                        thr = tol * (1.0 + abs(b))
                        if nb[0] * u[a, 0] + nb[1] * u[a, 1] + nb[2] * u[a, 2] - b < -thr:
                            bad[a] = True
                        if -(nb[0] * u[c, 0] + nb[1] * u[c, 1] + nb[2] * u[c, 2]) - b < -thr:
                            bad[c] = True
    # the rows of the agents with a violated row, grouped by agent (agents in index order)
    slot = np.full(N, -1, dtype=np.int64)
    A = 0
    for i in range(N):
        if bad[i]:
            slot[i] = A
            A += 1
    active = np.empty(A, dtype=np.int64)
    offsets = np.zeros(A + 1, dtype=np.int64)
    for i in range(N):
        if bad[i]:
            active[slot[i]] = i
            offsets[slot[i] + 1] = cnt[i]
    for q in range(A):
        offsets[q + 1] += offsets[q]
    K = offsets[A]
    n_out = np.empty((K, 3))
    b_out = np.empty(K)
    fill = offsets[:A].copy()
    for p in range(P):
        a, c = pi[p], pj[p]
        if bad[a]:
            r = fill[slot[a]]
            n_out[r, 0], n_out[r, 1], n_out[r, 2] = pn[p, 0], pn[p, 1], pn[p, 2]
            b_out[r] = pb[p]
            fill[slot[a]] += 1
        if bad[c]:
            r = fill[slot[c]]
            n_out[r, 0], n_out[r, 1], n_out[r, 2] = -pn[p, 0], -pn[p, 1], -pn[p, 2]
            b_out[r] = pb[p]
            fill[slot[c]] += 1
    return active, offsets, n_out, b_out, 2 * P, min_h
