"""Numba kernels for the simulator's per-agent work around the law (issue 16): the target state each
agent uses, the formation offsets of every slot and the logged slots and tracking errors — what
:mod:`encircle.sim.runner`, :mod:`encircle.sim.slots` and :mod:`encircle.sim.recorder` did with a few numpy
passes each (gathers, temporaries). Each kernel is one pass over the agents, with a ``parallel=True`` twin
(``prange`` over agents: every output element is computed by the same scalar expression, so the numbers
are the numpy code's bit for bit, whatever the number of threads — the tests hold them equal)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _gather_one(i, p, v, a, idx, op, ov, oa):
    j = idx[i]
    for c in range(3):
        op[i, c] = p[j, c]
        ov[i, c] = v[j, c]
        oa[i, c] = a[j, c]


@njit(cache=True, nogil=True)
def gather3_kernel(p, v, a, idx):
    """``(p[idx], v[idx], a[idx])`` of three ``(M, 3)`` arrays: each agent's row of its target."""
    n = idx.shape[0]
    op, ov, oa = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    for i in range(n):
        _gather_one(i, p, v, a, idx, op, ov, oa)
    return op, ov, oa


@njit(cache=True, nogil=True, parallel=True)
def gather3_kernel_parallel(p, v, a, idx):
    """:func:`gather3_kernel` over numba's threads."""
    n = idx.shape[0]
    op, ov, oa = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    for i in prange(n):
        _gather_one(i, p, v, a, idx, op, ov, oa)
    return op, ov, oa


@njit(cache=True, inline="always")
def _rotate_one(i, o, group, c, s, w, p, v, a):
    g = group[i]
    cg, sg, wg = c[g], s[g], w[g]
    o0, o1 = o[i, 0], o[i, 1]
    p0 = o0 * cg - o1 * sg
    p1 = o0 * sg + o1 * cg
    d0 = -(o0 * sg) - o1 * cg
    w2 = wg * wg
    p[i, 0], p[i, 1], p[i, 2] = p0, p1, 0.0
    v[i, 0], v[i, 1], v[i, 2] = wg * d0, wg * p0, 0.0
    a[i, 0], a[i, 1], a[i, 2] = 0.0 * d0 - w2 * p0, 0.0 * p0 - w2 * p1, 0.0


@njit(cache=True, nogil=True)
def rotate_kernel(o, group, c, s, w):
    """``(ϱ, ϱ̇, ϱ̈)`` ``(S, 3)`` of the body offsets ``o (S, 2)`` of slots in groups ``group (S,)`` turned
    by ``(cos θ_g, sin θ_g)`` at rate ``ω_g`` (per group ``c, s, w``): :meth:`encircle.sim.slots.SlotBook._rotate`'s
    arithmetic, element by element (``formations._rot`` with ψ̈ = 0)."""
    n = o.shape[0]
    p, v, a = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    for i in range(n):
        _rotate_one(i, o, group, c, s, w, p, v, a)
    return p, v, a


@njit(cache=True, nogil=True, parallel=True)
def rotate_kernel_parallel(o, group, c, s, w):
    """:func:`rotate_kernel` over numba's threads."""
    n = o.shape[0]
    p, v, a = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    for i in prange(n):
        _rotate_one(i, o, group, c, s, w, p, v, a)
    return p, v, a


@njit(cache=True, inline="always")
def _slot_one(i, pos, tp, idx, rho, hunter, slot, err):
    if hunter[i]:
        j = idx[i]
        s0 = tp[j, 0] + rho[i, 0]
        s1 = tp[j, 1] + rho[i, 1]
        slot[i, 0], slot[i, 1], slot[i, 2] = s0, s1, tp[j, 2] + rho[i, 2]
        err[i] = math.hypot(pos[i, 0] - s0, pos[i, 1] - s1)
    else:
        slot[i, 0], slot[i, 1], slot[i, 2] = np.nan, np.nan, np.nan
        err[i] = np.nan


@njit(cache=True, nogil=True)
def slot_track_kernel(pos, tp, idx, rho, hunter):
    """The logged slots ``tp[idx] + rho`` ``(N, 3)`` (NaN for non-hunters) and horizontal tracking errors
    ``hypot`` of ``pos − slot`` ``(N,)`` (NaN for non-hunters): :class:`encircle.sim.recorder.Recorder`'s record."""
    n = pos.shape[0]
    slot, err = np.empty((n, 3)), np.empty(n)
    for i in range(n):
        _slot_one(i, pos, tp, idx, rho, hunter, slot, err)
    return slot, err


@njit(cache=True, nogil=True, parallel=True)
def slot_track_kernel_parallel(pos, tp, idx, rho, hunter):
    """:func:`slot_track_kernel` over numba's threads."""
    n = pos.shape[0]
    slot, err = np.empty((n, 3)), np.empty(n)
    for i in prange(n):
        _slot_one(i, pos, tp, idx, rho, hunter, slot, err)
    return slot, err
