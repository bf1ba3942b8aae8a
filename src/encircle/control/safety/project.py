"""Exact projection of a 3-D command onto the half-spaces of one agent's barrier rows.

``min |u − û|²  s.t.  n_k · u ≥ b_k`` (k = 1..K) in R³ has its optimum on the intersection of at most
3 active rows. :func:`project_agent` finds it exactly by an outer loop on a working set ``V`` (the
rows û violates, then the rows each tentative solution violates): the projection onto the rows of
``V`` is found by trying every subset of 1 to 3 rows of ``V`` (closed form: ``u = û + Nᵀλ``,
``(N Nᵀ) λ = b − N û``) and keeping the nearest point that meets all of ``V``; if it meets every row
it is the optimum (the feasible set of all rows lies inside that of ``V``), else the rows it violates
join ``V``. ``V`` only grows, so the loop ends; in practice after one or two rounds with a handful of
rows. If no subset of ``V`` gives a point meeting ``V`` (the rows contradict each other: the agent is
squeezed from opposite sides) it reports failure and the caller falls back to the penalized QP.

Scalar loops over small arrays on purpose: where numba is installed (the ``fast`` extra) these
functions are compiled (``cache=True``: once per environment, then loaded from ``__pycache__``); without
it they run as plain Python (the same numbers, slower). ``project_agents.py_func`` is the uncompiled one.
"""

from __future__ import annotations

import numpy as np

try:
    from numba import njit

    _jit = njit(cache=True)
except ImportError:  # pragma: no cover - numba is an optional extra

    def _jit(fn):
        return fn


@_jit
def _solve3(g, r, m):
    """Solve the ``m × m`` (m ≤ 3) system ``g λ = r`` by Cramer's rule; ``(λ0, λ1, λ2, ok)``."""
    if m == 1:
        if g[0, 0] <= 1e-12:
            return 0.0, 0.0, 0.0, False
        return r[0] / g[0, 0], 0.0, 0.0, True
    if m == 2:
        det = g[0, 0] * g[1, 1] - g[0, 1] * g[1, 0]
        if abs(det) <= 1e-10 * (g[0, 0] * g[1, 1] + 1e-300):
            return 0.0, 0.0, 0.0, False
        return (r[0] * g[1, 1] - g[0, 1] * r[1]) / det, (g[0, 0] * r[1] - r[0] * g[1, 0]) / det, 0.0, True
    det = (
        g[0, 0] * (g[1, 1] * g[2, 2] - g[1, 2] * g[2, 1])
        - g[0, 1] * (g[1, 0] * g[2, 2] - g[1, 2] * g[2, 0])
        + g[0, 2] * (g[1, 0] * g[2, 1] - g[1, 1] * g[2, 0])
    )
    if abs(det) <= 1e-10 * (g[0, 0] * g[1, 1] * g[2, 2] + 1e-300):
        return 0.0, 0.0, 0.0, False
    l0 = (
        r[0] * (g[1, 1] * g[2, 2] - g[1, 2] * g[2, 1])
        - g[0, 1] * (r[1] * g[2, 2] - g[1, 2] * r[2])
        + g[0, 2] * (r[1] * g[2, 1] - g[1, 1] * r[2])
    ) / det
    l1 = (
        g[0, 0] * (r[1] * g[2, 2] - g[1, 2] * r[2])
        - r[0] * (g[1, 0] * g[2, 2] - g[1, 2] * g[2, 0])
        + g[0, 2] * (g[1, 0] * r[2] - r[1] * g[2, 0])
    ) / det
    l2 = (
        g[0, 0] * (g[1, 1] * r[2] - r[1] * g[2, 1])
        - g[0, 1] * (g[1, 0] * r[2] - r[1] * g[2, 0])
        + r[0] * (g[1, 0] * g[2, 1] - g[1, 1] * g[2, 0])
    ) / det
    return l0, l1, l2, True


@_jit
def _candidate(uh, N, B, idx, m, g, r, out):
    """The point on the rows ``idx[:m]`` nearest ``uh`` into ``out``; False if the rows are dependent or a
    multiplier is negative (then it is not the projection onto those rows' half-spaces)."""
    for a in range(m):
        ka = idx[a]
        r[a] = B[ka] - (N[ka, 0] * uh[0] + N[ka, 1] * uh[1] + N[ka, 2] * uh[2])
        for c in range(m):
            kc = idx[c]
            g[a, c] = N[ka, 0] * N[kc, 0] + N[ka, 1] * N[kc, 1] + N[ka, 2] * N[kc, 2]
    l0, l1, l2, ok = _solve3(g, r, m)
    if not ok or l0 < 0.0 or l1 < 0.0 or l2 < 0.0:
        return False
    lam = (l0, l1, l2)
    out[0], out[1], out[2] = uh[0], uh[1], uh[2]
    for a in range(m):
        ka = idx[a]
        for c in range(3):
            out[c] += lam[a] * N[ka, c]
    return True


@_jit
def _meets(u, N, B, rows, nrows, tol):
    for q in range(nrows):
        k = rows[q]
        if N[k, 0] * u[0] + N[k, 1] * u[1] + N[k, 2] * u[2] < B[k] - tol * (1.0 + abs(B[k])):
            return False
    return True


@_jit
def project_agent(uh, N, B, tol, out):
    """Project ``uh (3,)`` onto ``{u : N u ≥ B}`` (``N (K, 3)``, ``B (K,)``) into ``out (3,)``; returns
    ``(ok, meets_already)``: ``ok`` False when the rows contradict each other (``out`` = ``uh``)."""
    K = len(B)
    allrows = np.arange(K)
    out[0], out[1], out[2] = uh[0], uh[1], uh[2]
    if _meets(uh, N, B, allrows, K, tol):
        return True, True
    inV = np.zeros(K, dtype=np.bool_)
    V = np.empty(K, dtype=np.int64)
    nV = 0
    for k in range(K):
        if N[k, 0] * uh[0] + N[k, 1] * uh[1] + N[k, 2] * uh[2] < B[k] - tol * (1.0 + abs(B[k])):
            inV[k] = True
            V[nV] = k
            nV += 1
    g = np.zeros((3, 3))
    r = np.zeros(3)
    idx = np.zeros(3, dtype=np.int64)
    cand = np.zeros(3)
    best = np.zeros(3)
    for _ in range(K + 1):
        best_d = np.inf
        for a in range(nV):
            idx[0] = V[a]
            if _candidate(uh, N, B, idx, 1, g, r, cand) and _meets(cand, N, B, V, nV, tol):
                d = (cand[0] - uh[0]) ** 2 + (cand[1] - uh[1]) ** 2 + (cand[2] - uh[2]) ** 2
                if d < best_d:
                    best_d = d
                    best[:] = cand
            for b in range(a + 1, nV):
                idx[1] = V[b]
                if _candidate(uh, N, B, idx, 2, g, r, cand) and _meets(cand, N, B, V, nV, tol):
                    d = (cand[0] - uh[0]) ** 2 + (cand[1] - uh[1]) ** 2 + (cand[2] - uh[2]) ** 2
                    if d < best_d:
                        best_d = d
                        best[:] = cand
                for c in range(b + 1, nV):
                    idx[2] = V[c]
                    if _candidate(uh, N, B, idx, 3, g, r, cand) and _meets(cand, N, B, V, nV, tol):
                        d = (cand[0] - uh[0]) ** 2 + (cand[1] - uh[1]) ** 2 + (cand[2] - uh[2]) ** 2
                        if d < best_d:
                            best_d = d
                            best[:] = cand
                idx[1] = V[b]
            idx[0] = V[a]
        if best_d == np.inf:
            return False, False
        added = 0
        for k in range(K):
            if not inV[k] and N[k, 0] * best[0] + N[k, 1] * best[1] + N[k, 2] * best[2] < B[k] - tol * (1.0 + abs(B[k])):
                inV[k] = True
                V[nV] = k
                nV += 1
                added += 1
        if added == 0:
            out[0], out[1], out[2] = best[0], best[1], best[2]
            return True, False
    return False, False


@_jit
def project_agents(u_hat, offsets, N, B, tol):
    """:func:`project_agent` for A agents whose rows are ``N[offsets[a]:offsets[a+1]]``: ``(u (A, 3),
    ok (A,), changed (A,))``."""
    A = u_hat.shape[0]
    u = u_hat.copy()
    ok = np.ones(A, dtype=np.bool_)
    changed = np.zeros(A, dtype=np.bool_)
    out = np.zeros(3)
    for a in range(A):
        lo, hi = offsets[a], offsets[a + 1]
        if hi == lo:
            continue
        good, same = project_agent(u_hat[a], N[lo:hi], B[lo:hi], tol, out)
        ok[a] = good
        if good and not same:
            u[a, 0], u[a, 1], u[a, 2] = out[0], out[1], out[2]
            changed[a] = True
    return u, ok, changed
