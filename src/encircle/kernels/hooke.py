"""Numba kernels for Eq. 5 (Hooke's law with damping, docs/design.md §3.2): pair search by a spatial hash
and the summed pair force, plus the edge-list form.

Pair search
-----------
Cells of side ``h`` (``CELL_FACTOR`` times the search radius for the force kernel, the radius itself
for the pair/nearest searches). Agent i lies in the integer cell ``c_i = floor(p_i / h)`` (3-D). The
cell is *hashed* into a table of ``T = 2^k ≥ 2N`` buckets (:func:`_key`) and the agents are sorted
by key with a counting sort (O(N + T)), giving each bucket a contiguous run of agents. For agent i,
the cells its search ball touches are hashed and their buckets scanned; an agent j of a bucket is a
candidate only if its cell equals the cell being visited (two cells can share a bucket; without the
check a bucket hit by two of the visited cells would be counted twice).
Memory is O(N) whatever the swarm's extent: there is no dense grid over the bounding box, so a
swarm that spreads out (or a few agents far away) costs nothing extra.

Each unordered pair is evaluated once (j after i in the sorted order) and applied to both agents,
``u_ji = −u_ij`` (the pair term is odd), as :func:`encircle.control.avoidance.hooke_swarm` does.
The work runs in sorted order on copies of the positions/velocities so neighbours are close in
memory.

Pair decision
-------------
The searches (hash, Verlet list) look within ``candidate_radius(Rc)``; every kernel then keeps a pair
iff ``in_sensing_range(pair_distance(p_ji), Rc)`` and gives a coincident pair the direction of
``coincident_direction`` — the functions of :mod:`encircle.control.avoidance`, compiled here, so the
numpy and numba paths take the same decision on the same computed ``d`` (pairs at ``d = Rc`` to the
last bit included). The force kernels also return the numbers of coincident and unresolved
(receiver, neighbour) terms (see :mod:`encircle.control.avoidance`).

numba's on-disk cache tracks only this file: after a change to those functions, touch this file (or
clear ``__pycache__``) so the kernels are recompiled.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from encircle.control.avoidance import candidate_radius, coincident_direction, in_sensing_range, pair_distance

_distance = njit(cache=True, inline="always")(pair_distance)
_in_range = njit(cache=True, inline="always")(in_sensing_range)
_candidate_radius = njit(cache=True, inline="always")(candidate_radius)
_coincident_direction = njit(cache=True, inline="always")(coincident_direction)

PAIR_OUT = 0  # _pair_term: d > Rc, out not written
PAIR_IN = 1  # within Rc, d > 0
PAIR_COINCIDENT = 2  # d = 0, direction from coincident_direction
PAIR_UNRESOLVED = 3  # d = 0 with neither a relative velocity nor indices: out = 0

FORM_PAPER = 0
FORM_CONTINUOUS = 1

_PZ = np.int64(0x9E3779B1)  # odd multiplier (golden ratio · 2³²) for the vertical cell index


@njit(cache=True, inline="always")
def _key(cx, cy, cz, my, mask):
    """Hashed cell key: linear in x and y (``cx + my·cy``, ``my`` odd ≈ √T), multiplicative in z, mod T.
    Cells next to each other in x get consecutive keys and cells next to each other in y keys ``my``
    apart, so after the sort neighbouring cells are close in memory (a hash that mixes all bits, e.g.
    Teschner's XOR of primes, scatters them and costs a cache miss per lookup at large N). Odd ``my``
    makes ``cy ↦ my·cy mod T`` a bijection: a swarm strung out along x or y has no collisions."""
    return (cx + my * cy + _PZ * cz) & mask


def form_code(form: str) -> int:
    if form == "paper":
        return FORM_PAPER
    if form == "continuous":
        return FORM_CONTINUOUS
    raise ValueError(f"unknown Hooke form {form!r}")


@njit(cache=True, inline="always")
def _sign(a, b):
    """sign(b − a) for two indices."""
    if b > a:
        return 1
    if b < a:
        return -1
    return 0


@njit(cache=True, inline="always")
def _pair_term(px, py, pz, vx, vy, vz, Rc, Rs, alpha, beta, form, min_gap, id_i, id_j, out):
    """u_ij for p_ji = (px, py, pz), v_ji = (vx, vy, vz) and the agents' indices (``id_i = id_j``: unknown);
    writes out[0:3] unless the pair is out of range. Returns PAIR_OUT, PAIR_IN, PAIR_COINCIDENT or
    PAIR_UNRESOLVED. Same arithmetic, in the same order, as :func:`encircle.control.avoidance.hooke_pair_terms`."""
    d = _distance(px, py, pz)
    if not _in_range(d, Rc):
        return PAIR_OUT
    status = PAIR_IN
    if d == 0.0:
        nx, ny, nz, resolved = _coincident_direction(vx, vy, vz, _distance(vx, vy, vz), _sign(id_i, id_j))
        if not resolved:
            out[0] = 0.0
            out[1] = 0.0
            out[2] = 0.0
            return PAIR_UNRESOLVED
        status = PAIR_COINCIDENT
    else:
        nx, ny, nz = px / d, py / d, pz / d
    ddot = (nx * vx + ny * vy) + nz * vz
    gap = d - Rs
    if gap < min_gap:
        gap = min_gap
    spring = alpha / (gap * gap)
    fade = 1.0
    if form == 1:
        width = Rc - Rs
        spring = spring - alpha / (width * width)
        fade = (Rc - d) / width
        if fade < 0.0:
            fade = 0.0
        elif fade > 1.0:
            fade = 1.0
    out[0] = -spring * nx
    out[1] = -spring * ny
    out[2] = -spring * nz
    if ddot <= 0.0:
        b = beta * fade
        out[0] += b * vx
        out[1] += b * vy
        out[2] += b * vz
    return status


@njit(cache=True, nogil=True)
def _table_size(n):
    T = 16
    while T < 2 * n:
        T *= 2
    return T


@njit(cache=True, nogil=True)
def _row_stride(T):
    b = 0
    while (1 << (b + 1)) <= T:
        b += 1
    return np.int64((1 << ((b + 1) // 2)) + 1)


@njit(cache=True, nogil=True)
def build_cell_hash(pos, h):
    """Sort agents by hashed cell key (counting sort). Returns (order, cells_sorted (N,3) int64, start (T+1,), T)."""
    N = pos.shape[0]
    T = _table_size(N)
    mask = np.int64(T - 1)
    my = _row_stride(T)
    inv = 1.0 / h
    cells = np.empty((N, 3), dtype=np.int64)
    keys = np.empty(N, dtype=np.int64)
    count = np.zeros(T + 1, dtype=np.int64)
    for i in range(N):
        cx = np.int64(math.floor(pos[i, 0] * inv))
        cy = np.int64(math.floor(pos[i, 1] * inv))
        cz = np.int64(math.floor(pos[i, 2] * inv))
        cells[i, 0] = cx
        cells[i, 1] = cy
        cells[i, 2] = cz
        k = _key(cx, cy, cz, my, mask)
        keys[i] = k
        count[k + 1] += 1
    for k in range(T):
        count[k + 1] += count[k]
    start = count.copy()
    fill = count[:T].copy()
    order = np.empty(N, dtype=np.int64)
    for i in range(N):
        k = keys[i]
        order[fill[k]] = i
        fill[k] += 1
    cells_sorted = np.empty((N, 3), dtype=np.int64)
    for s in range(N):
        i = order[s]
        cells_sorted[s, 0] = cells[i, 0]
        cells_sorted[s, 1] = cells[i, 1]
        cells_sorted[s, 2] = cells[i, 2]
    return order, cells_sorted, start, T


#: the parallel kernels build their hash with :func:`build_cell_hash_parallel` from this many agents (below,
#: the serial build, ≈ 8 ns per agent, costs less than the two parallel regions' forks and joins)
HASH_PARALLEL_MIN_N = 50_000


@njit(cache=True, nogil=True)
def _cell_hash_for(pos, h):
    """The hash of a parallel kernel: :func:`build_cell_hash_parallel` from :data:`HASH_PARALLEL_MIN_N` agents."""
    if pos.shape[0] >= HASH_PARALLEL_MIN_N:
        return build_cell_hash_parallel(pos, h)
    return build_cell_hash(pos, h)


@njit(cache=True, nogil=True)
def _counting_sort(keys, T):
    """``order`` (agents by key, stable) and bucket ``start (T + 1,)`` of :func:`build_cell_hash`."""
    N = keys.shape[0]
    count = np.zeros(T + 1, dtype=np.int64)
    for i in range(N):
        count[keys[i] + 1] += 1
    for k in range(T):
        count[k + 1] += count[k]
    start = count.copy()
    fill = count[:T].copy()
    order = np.empty(N, dtype=np.int64)
    for i in range(N):
        k = keys[i]
        order[fill[k]] = i
        fill[k] += 1
    return order, start


@njit(cache=True, nogil=True, parallel=True)
def build_cell_hash_parallel(pos, h):
    """:func:`build_cell_hash` with the cells and keys computed and the sorted cells gathered over numba's
    threads (the counting sort between them stays serial): the same arrays."""
    N = pos.shape[0]
    T = _table_size(N)
    mask = np.int64(T - 1)
    my = _row_stride(T)
    inv = 1.0 / h
    cells = np.empty((N, 3), dtype=np.int64)
    keys = np.empty(N, dtype=np.int64)
    for i in prange(N):
        cx = np.int64(math.floor(pos[i, 0] * inv))
        cy = np.int64(math.floor(pos[i, 1] * inv))
        cz = np.int64(math.floor(pos[i, 2] * inv))
        cells[i, 0] = cx
        cells[i, 1] = cy
        cells[i, 2] = cz
        keys[i] = _key(cx, cy, cz, my, mask)
    order, start = _counting_sort(keys, T)
    cells_sorted = np.empty((N, 3), dtype=np.int64)
    for s in prange(N):
        i = order[s]
        cells_sorted[s, 0] = cells[i, 0]
        cells_sorted[s, 1] = cells[i, 1]
        cells_sorted[s, 2] = cells[i, 2]
    return order, cells_sorted, start, T


CELL_FACTOR = 2.0  # cell side = CELL_FACTOR · Rc: a ball of radius Rc touches 2 cells per axis (8 lookups, not 27)


@njit(cache=True, nogil=True)
def hooke_swarm_kernel(pos, vel, Rc, Rs, alpha, beta, form, min_gap, cell_factor=CELL_FACTOR):
    """Σ_j u_ij for every agent, candidate pairs found by the spatial hash within ``r =
    candidate_radius(Rc)``. Returns (N, 3), the number of pairs within Rc, and the numbers of
    coincident and unresolved (receiver, neighbour) terms (2 per such pair).

    The cells an agent's r-ball touches are ``floor((p ± r)/h)`` per axis: with ``h = 2 r`` at
    most 2 per axis, so 8 bucket lookups per agent (27 with ``h = r``)."""
    N = pos.shape[0]
    out = np.zeros((N, 3))
    if N < 2:
        return out, 0, 0, 0
    r = _candidate_radius(Rc)
    h = cell_factor * r
    inv = 1.0 / h
    order, cells, start, T = build_cell_hash(pos, h)
    mask = np.int64(T - 1)
    my = _row_stride(T)
    P = np.empty((N, 3))
    V = np.empty((N, 3))
    for s in range(N):
        i = order[s]
        for a in range(3):
            P[s, a] = pos[i, a]
            V[s, a] = vel[i, a]
    acc = np.zeros((N, 3))
    u = np.empty(3)
    npairs = 0
    ncoinc = 0
    nunres = 0
    for s in range(N):
        px, py, pz = P[s, 0], P[s, 1], P[s, 2]
        x0 = np.int64(math.floor((px - r) * inv))
        x1 = np.int64(math.floor((px + r) * inv))
        y0 = np.int64(math.floor((py - r) * inv))
        y1 = np.int64(math.floor((py + r) * inv))
        z0 = np.int64(math.floor((pz - r) * inv))
        z1 = np.int64(math.floor((pz + r) * inv))
        for qx in range(x0, x1 + 1):
            for qy in range(y0, y1 + 1):
                for qz in range(z0, z1 + 1):
                    k = _key(qx, qy, qz, my, mask)
                    b1 = start[k + 1]
                    if b1 <= s + 1:  # the whole bucket precedes s: those pairs were done from the other side
                        continue
                    b0 = start[k]
                    if b0 <= s:
                        b0 = s + 1
                    for t in range(b0, b1):
                        if cells[t, 0] != qx or cells[t, 1] != qy or cells[t, 2] != qz:
                            continue
                        st = _pair_term(
                            P[t, 0] - px,
                            P[t, 1] - py,
                            P[t, 2] - pz,
                            V[t, 0] - V[s, 0],
                            V[t, 1] - V[s, 1],
                            V[t, 2] - V[s, 2],
                            Rc,
                            Rs,
                            alpha,
                            beta,
                            form,
                            min_gap,
                            order[s],
                            order[t],
                            u,
                        )
                        if st != PAIR_OUT:
                            npairs += 1
                            if st != PAIR_IN:
                                ncoinc += 2
                                if st == PAIR_UNRESOLVED:
                                    nunres += 2
                            for a in range(3):
                                acc[s, a] += u[a]
                                acc[t, a] -= u[a]
    for s in range(N):
        i = order[s]
        for a in range(3):
            out[i, a] = acc[s, a]
    return out, npairs, ncoinc, nunres


@njit(cache=True, nogil=True)
def pairs_within_kernel(pos, radius):
    """All unordered pairs (i, j), i < j, with |p_i − p_j| ≤ radius (any order of rows), via the hash."""
    N = pos.shape[0]
    if N < 2:
        return np.empty((0, 2), dtype=np.int64)
    order, cells, start, T = build_cell_hash(pos, radius)
    mask = np.int64(T - 1)
    my = _row_stride(T)
    r2 = radius * radius
    cap = 4 * N + 16
    res = np.empty((cap, 2), dtype=np.int64)
    n = 0
    for s in range(N):
        i = order[s]
        cx, cy, cz = cells[s, 0], cells[s, 1], cells[s, 2]
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                for dz in range(-1, 2):
                    qx, qy, qz = cx + dx, cy + dy, cz + dz
                    k = _key(qx, qy, qz, my, mask)
                    b0 = max(start[k], s + 1)
                    for t in range(b0, start[k + 1]):
                        if cells[t, 0] != qx or cells[t, 1] != qy or cells[t, 2] != qz:
                            continue
                        j = order[t]
                        ddx = pos[j, 0] - pos[i, 0]
                        ddy = pos[j, 1] - pos[i, 1]
                        ddz = pos[j, 2] - pos[i, 2]
                        if ddx * ddx + ddy * ddy + ddz * ddz <= r2:
                            if n == cap:
                                cap *= 2
                                new = np.empty((cap, 2), dtype=np.int64)
                                new[:n] = res[:n]
                                res = new
                            res[n, 0] = min(i, j)
                            res[n, 1] = max(i, j)
                            n += 1
    return res[:n].copy()


@njit(cache=True, nogil=True)
def hooke_edges_kernel(
    recv, own_pos, own_vel, nb_pos, nb_vel, Rc, Rs, alpha, beta, form, min_gap, n_receivers, own_ids, nb_ids, use_ids
):
    """Edge-list form (:func:`encircle.control.avoidance.hooke_pair_accel`): Σ over received neighbours.
    ``own_ids (M,)``, ``nb_ids (E,)``: the agents' indices, read only if ``use_ids``. Returns (M, 3) and
    the numbers of coincident and unresolved edges."""
    out = np.zeros((n_receivers, 3))
    u = np.empty(3)
    ncoinc = 0
    nunres = 0
    for e in range(recv.shape[0]):
        r = recv[e]
        st = _pair_term(
            nb_pos[e, 0] - own_pos[r, 0],
            nb_pos[e, 1] - own_pos[r, 1],
            nb_pos[e, 2] - own_pos[r, 2],
            nb_vel[e, 0] - own_vel[r, 0],
            nb_vel[e, 1] - own_vel[r, 1],
            nb_vel[e, 2] - own_vel[r, 2],
            Rc,
            Rs,
            alpha,
            beta,
            form,
            min_gap,
            own_ids[r] if use_ids else 0,
            nb_ids[e] if use_ids else 0,
            u,
        )
        if st != PAIR_OUT:
            if st != PAIR_IN:
                ncoinc += 1
                if st == PAIR_UNRESOLVED:
                    nunres += 1
            for a in range(3):
                out[r, a] += u[a]
    return out, ncoinc, nunres


@njit(cache=True, nogil=True)
def nearest_within_kernel(pos, radius):
    """Distance to (and index of) each agent's nearest other agent if it is within ``radius``
    (``inf`` / −1 otherwise), by the same spatial hash. The minimum over agents is the swarm's
    minimum pair distance whenever that is ≤ radius."""
    N = pos.shape[0]
    nn = np.full(N, np.inf)
    idx = np.full(N, -1, dtype=np.int64)
    if N < 2:
        return nn, idx
    order, cells, start, T = build_cell_hash(pos, radius)
    mask = np.int64(T - 1)
    my = _row_stride(T)
    r2 = radius * radius
    best = np.full(N, np.inf)
    for s in range(N):
        i = order[s]
        cx, cy, cz = cells[s, 0], cells[s, 1], cells[s, 2]
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                for dz in range(-1, 2):
                    qx, qy, qz = cx + dx, cy + dy, cz + dz
                    k = _key(qx, qy, qz, my, mask)
                    for t in range(max(start[k], s + 1), start[k + 1]):
                        if cells[t, 0] != qx or cells[t, 1] != qy or cells[t, 2] != qz:
                            continue
                        j = order[t]
                        ddx = pos[j, 0] - pos[i, 0]
                        ddy = pos[j, 1] - pos[i, 1]
                        ddz = pos[j, 2] - pos[i, 2]
                        d2 = ddx * ddx + ddy * ddy + ddz * ddz
                        if d2 <= r2:
                            if d2 < best[i]:
                                best[i] = d2
                                idx[i] = j
                            if d2 < best[j]:
                                best[j] = d2
                                idx[j] = i
    for i in range(N):
        if idx[i] >= 0:
            nn[i] = math.sqrt(best[i])
    return nn, idx


@njit(cache=True, nogil=True)
def hooke_list_kernel(pos, vel, pairs, Rc, Rs, alpha, beta, form, min_gap):
    """Σ_j u_ij over a candidate pair list ``pairs (M, 2)`` (a superset of the pairs within Rc, e.g. a
    Verlet list): each pair kept by the same test as :func:`hooke_swarm_kernel` is applied to both
    agents, ``u_ji = −u_ij``. Returns (N, 3), the number of pairs within Rc, and the numbers of
    coincident and unresolved (receiver, neighbour) terms (2 per such pair)."""
    N = pos.shape[0]
    out = np.zeros((N, 3))
    u = np.empty(3)
    n = 0
    ncoinc = 0
    nunres = 0
    for k in range(pairs.shape[0]):
        i, j = pairs[k, 0], pairs[k, 1]
        st = _pair_term(
            pos[j, 0] - pos[i, 0],
            pos[j, 1] - pos[i, 1],
            pos[j, 2] - pos[i, 2],
            vel[j, 0] - vel[i, 0],
            vel[j, 1] - vel[i, 1],
            vel[j, 2] - vel[i, 2],
            Rc,
            Rs,
            alpha,
            beta,
            form,
            min_gap,
            i,
            j,
            u,
        )
        if st != PAIR_OUT:
            n += 1
            if st != PAIR_IN:
                ncoinc += 2
                if st == PAIR_UNRESOLVED:
                    nunres += 2
            for a in range(3):
                out[i, a] += u[a]
                out[j, a] -= u[a]
    return out, n, ncoinc, nunres


@njit(cache=True, nogil=True)
def moved_more_than(pos, ref, dist):
    """True if any agent is farther than ``dist`` from its reference position (early exit)."""
    lim2 = dist * dist
    for i in range(pos.shape[0]):
        dx = pos[i, 0] - ref[i, 0]
        dy = pos[i, 1] - ref[i, 1]
        dz = pos[i, 2] - ref[i, 2]
        if dx * dx + dy * dy + dz * dz > lim2:
            return True
    return False


# ----------------------------------------------------------------------------------- parallel variants
@njit(cache=True, nogil=True)
def _list_buffers(nt, N):
    return np.empty((nt, N, 3)), np.zeros((nt, 3), dtype=np.int64), np.empty((N, 3))


@njit(cache=True, parallel=True, nogil=True)
def hooke_list_kernel_parallel(pos, vel, pairs, Rc, Rs, alpha, beta, form, min_gap, n_threads):
    """:func:`hooke_list_kernel` over numba's threads: the pair list cut into ``n_threads`` contiguous chunks, each summed into its own ``(N, 3)`` buffer, the buffers added in thread order. The same
    pair terms; only the order of the additions per agent differs from the single-thread kernel
    (results equal to rounding, ~1e-16 relative; deterministic for a given number of threads)."""
    N = pos.shape[0]
    P = pairs.shape[0]
    nt = max(1, min(n_threads, P // 256 + 1))
    # allocated by serial helpers and zeroed by the threads themselves: in a parallel kernel np.zeros is a
    # parallel region of its own (a fork and a join each, which cost more than the zeroing at 10,000 agents)
    buf, cnt, out = _list_buffers(nt, N)
    for c in prange(nt):
        bc = buf[c]
        for i in range(N):
            for a in range(3):
                bc[i, a] = 0.0
        u = np.empty(3)
        k0 = (P * c) // nt
        k1 = (P * (c + 1)) // nt
        for k in range(k0, k1):
            i, j = pairs[k, 0], pairs[k, 1]
            st = _pair_term(
                pos[j, 0] - pos[i, 0],
                pos[j, 1] - pos[i, 1],
                pos[j, 2] - pos[i, 2],
                vel[j, 0] - vel[i, 0],
                vel[j, 1] - vel[i, 1],
                vel[j, 2] - vel[i, 2],
                Rc,
                Rs,
                alpha,
                beta,
                form,
                min_gap,
                i,
                j,
                u,
            )
            if st != PAIR_OUT:
                cnt[c, 0] += 1
                if st != PAIR_IN:
                    cnt[c, 1] += 2
                    if st == PAIR_UNRESOLVED:
                        cnt[c, 2] += 2
                for a in range(3):
                    buf[c, i, a] += u[a]
                    buf[c, j, a] -= u[a]
    for i in prange(N):
        for a in range(3):
            acc = 0.0
            for c in range(nt):
                acc += buf[c, i, a]
            out[i, a] = acc
    n, ncoinc, nunres = 0, 0, 0
    for c in range(nt):
        n += cnt[c, 0]
        ncoinc += cnt[c, 1]
        nunres += cnt[c, 2]
    return out, n, ncoinc, nunres


@njit(cache=True, nogil=True)
def _zeros_int(n):
    return np.zeros(n, dtype=np.int64)


@njit(cache=True, inline="always")
def _pairs_into(s, pos, order, cells, start, my, mask, r2, res, n0, cap):
    """The pairs (i, j) of sorted agent s with the agents after it in the sorted order within ``sqrt(r2)``,
    in the order :func:`pairs_within_kernel` finds them, into ``res[n0:cap]``: the pairs that fit are
    written, all are counted (``cap = n0``: count only). Returns how many."""
    i = order[s]
    cx, cy, cz = cells[s, 0], cells[s, 1], cells[s, 2]
    n = n0
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            for dz in range(-1, 2):
                qx, qy, qz = cx + dx, cy + dy, cz + dz
                k = _key(qx, qy, qz, my, mask)
                b0 = max(start[k], s + 1)
                for t in range(b0, start[k + 1]):
                    if cells[t, 0] != qx or cells[t, 1] != qy or cells[t, 2] != qz:
                        continue
                    j = order[t]
                    ddx = pos[j, 0] - pos[i, 0]
                    ddy = pos[j, 1] - pos[i, 1]
                    ddz = pos[j, 2] - pos[i, 2]
                    if ddx * ddx + ddy * ddy + ddz * ddz <= r2:
                        if n < cap:
                            res[n, 0] = min(i, j)
                            res[n, 1] = max(i, j)
                        n += 1
    return n - n0


@njit(cache=True, nogil=True)
def _chunk_buffers(nt, cap):
    return np.empty((nt, cap, 2), dtype=np.int64), np.zeros(nt + 1, dtype=np.int64)


@njit(cache=True, parallel=True, nogil=True)
def pairs_within_kernel_parallel(pos, radius, expect=0, n_threads=2):
    """:func:`pairs_within_kernel` over numba's threads: the sorted agents cut into one contiguous range per
    thread, each thread's pairs found once into its own buffer (room for ``expect`` pairs in all, e.g. the
    last search's count, or 4 per agent; ``n_threads`` ranges), the buffers concatenated in range order — the same rows in the
    same order. A buffer too small: the search again in two passes (count per agent, fill at the prefix sums)."""
    N = pos.shape[0]
    if N < 2:
        return np.empty((0, 2), dtype=np.int64)
    order, cells, start, T = _cell_hash_for(pos, radius)
    mask = np.int64(T - 1)
    my = _row_stride(T)
    r2 = radius * radius
    nt = max(1, min(n_threads, N // 1024 + 1))  # ranges (any number gives the same rows)
    cap = max(expect, 4 * N) // nt + 64
    buf, off = _chunk_buffers(nt, cap)
    for c in prange(nt):
        n = 0
        for s in range((N * c) // nt, (N * (c + 1)) // nt):
            n += _pairs_into(s, pos, order, cells, start, my, mask, r2, buf[c], n, cap)
        off[c + 1] = n
    fits = True
    for c in range(nt):
        fits = fits and off[c + 1] <= cap
        off[c + 1] += off[c]
    if not fits:
        return _pairs_two_pass(pos, order, cells, start, my, mask, r2)
    res = np.empty((off[nt], 2), dtype=np.int64)
    for c in prange(nt):
        o = off[c]
        for q in range(off[c + 1] - o):
            res[o + q, 0] = buf[c, q, 0]
            res[o + q, 1] = buf[c, q, 1]
    return res


@njit(cache=True, parallel=True, nogil=True)
def _pairs_two_pass(pos, order, cells, start, my, mask, r2):
    """The pairs of :func:`pairs_within_kernel_parallel` in two passes (count per agent, fill at the prefix sums)."""
    N = pos.shape[0]
    counts = _zeros_int(N + 1)  # not np.zeros: a parallel region of its own in a parallel kernel
    dummy = np.empty((1, 2), dtype=np.int64)
    for s in prange(N):
        counts[s + 1] = _pairs_into(s, pos, order, cells, start, my, mask, r2, dummy, 0, 0)
    for s in range(N):
        counts[s + 1] += counts[s]
    res = np.empty((counts[N], 2), dtype=np.int64)
    for s in prange(N):
        _pairs_into(s, pos, order, cells, start, my, mask, r2, res, counts[s], res.shape[0])
    return res


@njit(cache=True, inline="always")
def _nearest_of(s, pos, order, cells, start, my, mask, inv, radius, r2, ra2, rb2):
    """Sorted agent s's nearest other agent within ``radius`` (squared distance, index; inf / −1 if none),
    and how many agents after it in the sorted order are within ``sqrt(ra2)`` and ``sqrt(rb2)``."""
    i = order[s]
    px, py, pz = pos[i, 0], pos[i, 1], pos[i, 2]
    best = np.inf
    bj = -1
    na = 0
    nb = 0
    x0 = np.int64(math.floor((px - radius) * inv))
    x1 = np.int64(math.floor((px + radius) * inv))
    y0 = np.int64(math.floor((py - radius) * inv))
    y1 = np.int64(math.floor((py + radius) * inv))
    z0 = np.int64(math.floor((pz - radius) * inv))
    z1 = np.int64(math.floor((pz + radius) * inv))
    for qx in range(x0, x1 + 1):
        for qy in range(y0, y1 + 1):
            for qz in range(z0, z1 + 1):
                k = _key(qx, qy, qz, my, mask)
                for t in range(start[k], start[k + 1]):
                    if t == s or cells[t, 0] != qx or cells[t, 1] != qy or cells[t, 2] != qz:
                        continue
                    j = order[t]
                    ddx = pos[j, 0] - px
                    ddy = pos[j, 1] - py
                    ddz = pos[j, 2] - pz
                    d2 = ddx * ddx + ddy * ddy + ddz * ddz
                    if d2 <= r2 and (d2 < best or (d2 == best and j < bj)):
                        best = d2
                        bj = j
                    if t > s:
                        if d2 <= ra2:
                            na += 1
                        if d2 <= rb2:
                            nb += 1
    return best, bj, na, nb


@njit(cache=True, nogil=True)
def _nearest_setup(pos, radius):
    order, cells, start, T = build_cell_hash(pos, radius)
    return order, cells, start, np.int64(T - 1), _row_stride(T), 1.0 / radius


@njit(cache=True, nogil=True)
def _nearest_setup_parallel(pos, radius):
    order, cells, start, T = _cell_hash_for(pos, radius)
    return order, cells, start, np.int64(T - 1), _row_stride(T), 1.0 / radius


@njit(cache=True, nogil=True)
def nearest_counts_kernel(pos, radius, ra, rb):
    """Per agent the distance to and index of the nearest other agent within ``radius`` (inf / −1 if none;
    of equally near ones the lowest index), and the numbers of unordered pairs within ``ra`` and ``rb``
    (both ≤ ``radius``; squared distances compared, as :func:`pairs_within_kernel` does). Cells of side
    ``radius``; each agent's search is independent of the others' (:func:`nearest_counts_kernel_parallel`
    runs them in parallel), every pair is looked at from both sides."""
    N = pos.shape[0]
    nn = np.full(N, np.inf)
    idx = np.full(N, -1, dtype=np.int64)
    if N < 2:
        return nn, idx, 0, 0
    order, cells, start, mask, my, inv = _nearest_setup(pos, radius)
    r2, ra2, rb2 = radius * radius, ra * ra, rb * rb
    na = 0
    nb = 0
    for s in range(N):
        best, bj, a, b = _nearest_of(s, pos, order, cells, start, my, mask, inv, radius, r2, ra2, rb2)
        i = order[s]
        if bj >= 0:
            nn[i] = math.sqrt(best)
            idx[i] = bj
        na += a
        nb += b
    return nn, idx, na, nb


@njit(cache=True, parallel=True, nogil=True)
def nearest_counts_kernel_parallel(pos, radius, ra, rb):
    """:func:`nearest_counts_kernel` with the agents' searches spread over numba's threads: the same numbers."""
    N = pos.shape[0]
    nn = np.full(N, np.inf)
    idx = np.full(N, -1, dtype=np.int64)
    if N < 2:
        return nn, idx, 0, 0
    order, cells, start, mask, my, inv = _nearest_setup_parallel(pos, radius)
    r2, ra2, rb2 = radius * radius, ra * ra, rb * rb
    na = 0
    nb = 0
    for s in prange(N):
        best, bj, a, b = _nearest_of(s, pos, order, cells, start, my, mask, inv, radius, r2, ra2, rb2)
        i = order[s]
        if bj >= 0:
            nn[i] = math.sqrt(best)
            idx[i] = bj
        na += a
        nb += b
    return nn, idx, na, nb


@njit(cache=True, nogil=True)
def nearest_of_kernel(pos, radius, agents):
    """The nearest other agent within ``radius`` of each of ``agents`` only (distance or inf, index or −1;
    ties: the lowest index): the second, wider search of the distance check for the few agents the first
    one left without a neighbour."""
    M = agents.shape[0]
    nn = np.full(M, np.inf)
    idx = np.full(M, -1, dtype=np.int64)
    if pos.shape[0] < 2 or M == 0:
        return nn, idx
    order, cells, start, mask, my, inv = _nearest_setup(pos, radius)
    where = np.empty(pos.shape[0], dtype=np.int64)
    for s in range(pos.shape[0]):
        where[order[s]] = s
    r2 = radius * radius
    for q in range(M):
        best, bj, _, _ = _nearest_of(where[agents[q]], pos, order, cells, start, my, mask, inv, radius, r2, 0.0, 0.0)
        if bj >= 0:
            nn[q] = math.sqrt(best)
            idx[q] = bj
    return nn, idx


@njit(cache=True, nogil=True)
def sort_pairs_kernel(pairs, n):
    """Rows ``(i, j)`` of distinct pairs with ``0 ≤ i < n`` sorted lexicographically — what
    ``pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]`` gives (rows are distinct, so order is total), in
    O(P + n): a counting sort on i, then each i's few j by insertion."""
    P = pairs.shape[0]
    start = np.zeros(n + 1, dtype=np.int64)
    for r in range(P):
        start[pairs[r, 0] + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:n].copy()
    out = np.empty((P, 2), dtype=np.int64)
    for r in range(P):
        i = pairs[r, 0]
        q = fill[i]
        out[q, 0] = i
        out[q, 1] = pairs[r, 1]
        fill[i] += 1
    for i in range(n):
        for a in range(start[i] + 1, start[i + 1]):
            j = out[a, 1]
            b = a - 1
            while b >= start[i] and out[b, 1] > j:
                out[b + 1, 1] = out[b, 1]
                b -= 1
            out[b + 1, 1] = j
    return out
