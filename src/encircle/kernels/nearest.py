"""Numba kernels of the simulator's full-rate distance check over a Verlet neighbour list (issue 16): per
agent the list of every other agent within ``radius + skin`` (the spatial hash of :mod:`encircle.kernels.hooke`,
cells of that side), rebuilt only when some agent has moved half the skin, and per period each agent's
nearest neighbour within ``radius`` and the pair counts from its list alone. The same numbers as
:func:`encircle.kernels.hooke.nearest_counts_kernel`: the same squared distances (same expression), the
same tie rule (the lowest index), each pair counted once (``j > i``)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from encircle.kernels.hooke import _cell_hash_for, _key, _row_stride, _zeros_int, build_cell_hash


@njit(cache=True, inline="always")
def _neighbours_of(s, pos, order, cells, start, my, mask, r2, out, n0, write):
    """Every agent within ``sqrt(r2)`` of sorted agent s (cells of side ≥ that radius: 27 to visit),
    written to ``out[n0:]`` when ``write``; returns how many."""
    i = order[s]
    cx, cy, cz = cells[s, 0], cells[s, 1], cells[s, 2]
    px, py, pz = pos[i, 0], pos[i, 1], pos[i, 2]
    n = n0
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            for dz in range(-1, 2):
                qx, qy, qz = cx + dx, cy + dy, cz + dz
                k = _key(qx, qy, qz, my, mask)
                for t in range(start[k], start[k + 1]):
                    if t == s or cells[t, 0] != qx or cells[t, 1] != qy or cells[t, 2] != qz:
                        continue
                    j = order[t]
                    ddx = pos[j, 0] - px
                    ddy = pos[j, 1] - py
                    ddz = pos[j, 2] - pz
                    if ddx * ddx + ddy * ddy + ddz * ddz <= r2:
                        if write:
                            out[n] = j
                        n += 1
    return n - n0


@njit(cache=True, nogil=True)
def neighbour_lists_kernel(pos, radius):
    """Per agent the others within ``radius``: ``(first (N + 1,), nbr (L,))``, agent i's being
    ``nbr[first[i]:first[i + 1]]`` (in the hash's order)."""
    order, cells, start, T = build_cell_hash(pos, radius)
    return _lists(pos, radius, order, cells, start, T)


@njit(cache=True, nogil=True, parallel=True)
def neighbour_lists_kernel_parallel(pos, radius):
    """:func:`neighbour_lists_kernel` over numba's threads (count, prefix sums, fill): the same lists."""
    order, cells, start, T = _cell_hash_for(pos, radius)
    N = pos.shape[0]
    mask = np.int64(T - 1)
    my = _row_stride(T)
    r2 = radius * radius
    counts = _zeros_int(N + 1)
    dummy = np.empty(1, dtype=np.int64)
    for s in prange(N):
        counts[order[s] + 1] = _neighbours_of(s, pos, order, cells, start, my, mask, r2, dummy, 0, False)
    for i in range(N):
        counts[i + 1] += counts[i]
    nbr = np.empty(counts[N], dtype=np.int64)
    for s in prange(N):
        _neighbours_of(s, pos, order, cells, start, my, mask, r2, nbr, counts[order[s]], True)
    return counts, nbr


@njit(cache=True, nogil=True)
def _lists(pos, radius, order, cells, start, T):
    N = pos.shape[0]
    mask = np.int64(T - 1)
    my = _row_stride(T)
    r2 = radius * radius
    counts = np.zeros(N + 1, dtype=np.int64)
    dummy = np.empty(1, dtype=np.int64)
    for s in range(N):
        counts[order[s] + 1] = _neighbours_of(s, pos, order, cells, start, my, mask, r2, dummy, 0, False)
    for i in range(N):
        counts[i + 1] += counts[i]
    nbr = np.empty(counts[N], dtype=np.int64)
    for s in range(N):
        _neighbours_of(s, pos, order, cells, start, my, mask, r2, nbr, counts[order[s]], True)
    return counts, nbr


@njit(cache=True, inline="always")
def _nearest_in_list(i, pos, first, nbr, r2, ra2, rb2):
    px, py, pz = pos[i, 0], pos[i, 1], pos[i, 2]
    best = np.inf
    bj = -1
    na = 0
    nb = 0
    for q in range(first[i], first[i + 1]):
        j = nbr[q]
        ddx = pos[j, 0] - px
        ddy = pos[j, 1] - py
        ddz = pos[j, 2] - pz
        d2 = ddx * ddx + ddy * ddy + ddz * ddz
        if d2 <= r2 and (d2 < best or (d2 == best and j < bj)):
            best = d2
            bj = j
        if j > i:
            if d2 <= ra2:
                na += 1
            if d2 <= rb2:
                nb += 1
    return best, bj, na, nb


@njit(cache=True, nogil=True)
def nearest_counts_lists_kernel(pos, first, nbr, radius, ra, rb):
    """:func:`encircle.kernels.hooke.nearest_counts_kernel` with each agent's candidates from its list (a
    superset of the agents within ``radius``): ``(nn, idx, n within ra, n within rb)``."""
    N = pos.shape[0]
    nn = np.full(N, np.inf)
    idx = np.full(N, -1, dtype=np.int64)
    r2, ra2, rb2 = radius * radius, ra * ra, rb * rb
    na = 0
    nb = 0
    for i in range(N):
        best, bj, a, b = _nearest_in_list(i, pos, first, nbr, r2, ra2, rb2)
        if bj >= 0:
            nn[i] = math.sqrt(best)
            idx[i] = bj
        na += a
        nb += b
    return nn, idx, na, nb


@njit(cache=True, nogil=True, parallel=True)
def nearest_counts_lists_kernel_parallel(pos, first, nbr, radius, ra, rb):
    """:func:`nearest_counts_lists_kernel` over numba's threads: the same numbers."""
    N = pos.shape[0]
    nn = np.full(N, np.inf)
    idx = np.full(N, -1, dtype=np.int64)
    r2, ra2, rb2 = radius * radius, ra * ra, rb * rb
    na = 0
    nb = 0
    for i in prange(N):
        best, bj, a, b = _nearest_in_list(i, pos, first, nbr, r2, ra2, rb2)
        if bj >= 0:
            nn[i] = math.sqrt(best)
            idx[i] = bj
        na += a
        nb += b
    return nn, idx, na, nb
