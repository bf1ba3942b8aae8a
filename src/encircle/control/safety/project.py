"""Exact projection of a 3-D command onto the half-spaces of one agent's barrier rows.

``min |u − û|²  s.t.  n_k · u ≥ b_k`` (k = 1..K) in R³ has its optimum on the intersection of at most
3 active rows. :func:`project_agent` finds it exactly by an outer loop on a working set ``V``: the
row most violated at the current point joins ``V`` and the point becomes the projection onto the rows of
``V``, found by trying the subsets of 1 to 3 rows of ``V`` (closed form: ``u = û + Nᵀλ``, ``(N Nᵀ) λ =
b − N û``, ``λ ≥ 0``) and keeping the nearest point that meets all of ``V``; when it meets every row it is
the optimum (the feasible set of all rows lies inside that of ``V``). Only the subsets that contain the
row just added are tried: the projection onto ``V`` has it active, since the previous point — the
projection onto the rest of ``V`` — violates it (every subset is tried where none of those works, which
only happens with several rows through one point). ``V`` only grows, so the loop ends; in practice after
one to three rounds. If no subset of ``V`` gives a point meeting ``V`` (the rows contradict each other:
the agent is squeezed from opposite sides) it reports failure; :func:`safe_commands` then caps the rows
at the backup command.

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
def _nearest_on(uh, N, B, V, nV, first, tol, g, r, idx, cand, best):
    """The nearest point to ``uh`` among the candidates of the subsets of 1 to 3 rows of ``V[:nV]`` that
    contain ``V[first]`` if ``first ≥ 0`` (every subset if ``first < 0``) and meet every row of ``V``, into
    ``best``; returns its squared distance (``inf``: none)."""
    best_d = np.inf
    for a in range(nV):
        if first >= 0 and a != first:
            continue
        idx[0] = V[a]
        if _candidate(uh, N, B, idx, 1, g, r, cand) and _meets(cand, N, B, V, nV, tol):
            d = (cand[0] - uh[0]) ** 2 + (cand[1] - uh[1]) ** 2 + (cand[2] - uh[2]) ** 2
            if d < best_d:
                best_d = d
                best[0], best[1], best[2] = cand[0], cand[1], cand[2]
        for b in range(nV):
            if b == a or (first < 0 and b < a):
                continue
            idx[0], idx[1] = V[a], V[b]
            if _candidate(uh, N, B, idx, 2, g, r, cand) and _meets(cand, N, B, V, nV, tol):
                d = (cand[0] - uh[0]) ** 2 + (cand[1] - uh[1]) ** 2 + (cand[2] - uh[2]) ** 2
                if d < best_d:
                    best_d = d
                    best[0], best[1], best[2] = cand[0], cand[1], cand[2]
            for c in range(b + 1, nV):
                if c == a:
                    continue
                idx[0], idx[1], idx[2] = V[a], V[b], V[c]
                if _candidate(uh, N, B, idx, 3, g, r, cand) and _meets(cand, N, B, V, nV, tol):
                    d = (cand[0] - uh[0]) ** 2 + (cand[1] - uh[1]) ** 2 + (cand[2] - uh[2]) ** 2
                    if d < best_d:
                        best_d = d
                        best[0], best[1], best[2] = cand[0], cand[1], cand[2]
    return best_d


@_jit
def _project_rows(uh, N, B, tol, out, inV, V, g, r, idx, cand, best):
    """:func:`project_agent` with its work arrays passed in (``inV``, ``V`` of length ≥ K; ``g`` 3×3; ``r``,
    ``cand``, ``best`` (3,); ``idx`` (3,) int): no allocation per call (module docstring)."""
    K = len(B)
    out[0], out[1], out[2] = uh[0], uh[1], uh[2]
    for k in range(K):
        inV[k] = False
    nV = 0
    x0, x1, x2 = uh[0], uh[1], uh[2]
    for _ in range(K):
        worst, kw = 0.0, -1  # the most violated row at the current point (scaled like the tolerance)
        for k in range(K):
            if inV[k]:
                continue
            e = (B[k] - (N[k, 0] * x0 + N[k, 1] * x1 + N[k, 2] * x2)) - tol * (1.0 + abs(B[k]))
            if e > worst:
                worst, kw = e, k
        if kw < 0:
            if nV == 0:
                return True, True
            out[0], out[1], out[2] = x0, x1, x2
            return True, False
        inV[kw] = True
        V[nV] = kw
        nV += 1
        # the projection onto the rows of V has the new row active (the previous point violates it)
        if _nearest_on(uh, N, B, V, nV, nV - 1, tol, g, r, idx, cand, best) == np.inf:
            # only in degenerate cases (several rows through one point): every subset
            if _nearest_on(uh, N, B, V, nV, -1, tol, g, r, idx, cand, best) == np.inf:
                return False, False
        x0, x1, x2 = best[0], best[1], best[2]
    out[0], out[1], out[2] = x0, x1, x2
    return True, False


@_jit
def project_agent(uh, N, B, tol, out):
    """Project ``uh (3,)`` onto ``{u : N u ≥ B}`` (``N (K, 3)``, ``B (K,)``) into ``out (3,)``; returns
    ``(ok, meets_already)``: ``ok`` False when the rows contradict each other (``out`` = ``uh``)."""
    K = len(B)
    return _project_rows(
        uh, N, B, tol, out, np.zeros(K, dtype=np.bool_), np.empty(K, dtype=np.int64), np.zeros((3, 3)), np.zeros(3),
        np.zeros(3, dtype=np.int64), np.zeros(3), np.zeros(3),
    )  # fmt: skip


@_jit
def project_agents(u_hat, offsets, N, B, tol):
    """:func:`project_agent` for A agents whose rows are ``N[offsets[a]:offsets[a+1]]``: ``(u (A, 3),
    ok (A,), changed (A,))``. The work arrays are allocated once for all agents."""
    A = u_hat.shape[0]
    u = u_hat.copy()
    ok = np.ones(A, dtype=np.bool_)
    changed = np.zeros(A, dtype=np.bool_)
    out = np.zeros(3)
    kmax = 0
    for a in range(A):
        kmax = max(kmax, offsets[a + 1] - offsets[a])
    inV = np.zeros(kmax, dtype=np.bool_)
    V = np.empty(kmax, dtype=np.int64)
    g = np.zeros((3, 3))
    r = np.zeros(3)
    idx = np.zeros(3, dtype=np.int64)
    cand = np.zeros(3)
    best = np.zeros(3)
    for a in range(A):
        lo, hi = offsets[a], offsets[a + 1]
        if hi == lo:
            continue
        good, same = _project_rows(u_hat[a], N[lo:hi], B[lo:hi], tol, out, inV, V, g, r, idx, cand, best)
        ok[a] = good
        if good and not same:
            u[a, 0], u[a, 1], u[a, 2] = out[0], out[1], out[2]
            changed[a] = True
    return u, ok, changed


@_jit
def _norm2(x):
    return x[0] * x[0] + x[1] * x[1] + x[2] * x[2]


@_jit
def _onto_sphere(u0, us, a_max, out):
    """``out = u0 + s (us − u0)`` with the largest ``s ∈ [0, 1]`` such that ``|out| ≤ a_max`` (``|u0| ≤ a_max``;
    :func:`~encircle.control.safety.allocation.budget_scale`, the same operations)."""
    t0, t1, t2 = us[0] - u0[0], us[1] - u0[1], us[2] - u0[2]
    tt = t0 * t0 + t1 * t1 + t2 * t2
    at = u0[0] * t0 + u0[1] * t1 + u0[2] * t2
    aa = _norm2(u0)
    s = 1.0
    if tt > 0:
        s = (-at + np.sqrt(max(at * at - tt * (aa - a_max * a_max), 0.0))) / tt
    s = min(max(s, 0.0), 1.0)
    out[0], out[1], out[2] = u0[0] + s * t0, u0[1] + s * t1, u0[2] + s * t2


@_jit
def _safe_one(uh, N, B, a_max, tol, out, zero, u0, inV, V, g, r, idx, cand, best):
    """The projection of ``uh`` onto the rows, brought within ``a_max`` along the segment to ``u0``, the
    shortest command meeting the rows; into ``out``. Returns ``(status, changed)``: status 0 done, 1 the rows
    contradict each other (``out`` undefined), 2 no command within ``a_max`` meets them (``out`` = ``u0``
    scaled to ``a_max``: the largest push along the least-norm direction)."""
    ok, same = _project_rows(uh, N, B, tol, out, inV, V, g, r, idx, cand, best)
    if not ok:
        return 1, False
    lim = (a_max * (1.0 + 1e-9)) ** 2
    if _norm2(out) <= lim:
        return 0, not same
    ok0, _ = _project_rows(zero, N, B, tol, u0, inV, V, g, r, idx, cand, best)
    if not ok0:  # not reached (the rows have a solution, so has the projection of 0): as contradicting rows
        return 1, False
    if _norm2(u0) > lim:
        k = a_max / np.sqrt(_norm2(u0))
        out[0], out[1], out[2] = k * u0[0], k * u0[1], k * u0[2]
        return 2, True
    cand[0], cand[1], cand[2] = out[0], out[1], out[2]
    _onto_sphere(u0, cand, a_max, out)
    return 0, True


@_jit
def safe_commands(u_hat, offsets, N, B, ub, a_max, tol):
    """The safety layer's commands for A agents (docs/design.md §3.2; :class:`~encircle.control.safety.barrier.
    BrakingBarrier`): ``(u (A, 3), status (A,))``. Agent ``a`` has the rows ``N[offsets[a]:offsets[a+1]] · u ≥
    B[...]`` and the backup command ``ub[a]`` (``|ub[a]| ≤ a_max``). Its command is the projection of
    ``u_hat[a]`` onto its rows (:func:`project_agent`), brought within ``a_max`` along the segment to the
    shortest command that meets them (status 0). Where its rows contradict each other (status 1) they are
    capped at the backup, ``B_k ← min(B_k, N_k · ub[a])`` — which ``ub[a]`` meets, so the same steps then
    succeed (the backup itself if rounding still defeats them). Where the rows have a solution but none
    within ``a_max`` (status 2: the rows of a pair already inside its margin) the command is the shortest
    solution ``u0`` scaled to ``a_max``, the largest push in its direction."""
    A = u_hat.shape[0]
    u = u_hat.copy()
    status = np.zeros(A, dtype=np.int64)
    kmax = 0
    for a in range(A):
        kmax = max(kmax, offsets[a + 1] - offsets[a])
    inV = np.zeros(kmax, dtype=np.bool_)
    V = np.empty(kmax, dtype=np.int64)
    Bc = np.empty(kmax)
    g = np.zeros((3, 3))
    r = np.zeros(3)
    idx = np.zeros(3, dtype=np.int64)
    cand = np.zeros(3)
    best = np.zeros(3)
    out = np.zeros(3)
    zero = np.zeros(3)
    u0 = np.zeros(3)
    for a in range(A):
        lo, hi = offsets[a], offsets[a + 1]
        if hi == lo:
            continue
        Na = N[lo:hi]
        st, changed = _safe_one(u_hat[a], Na, B[lo:hi], a_max, tol, out, zero, u0, inV, V, g, r, idx, cand, best)
        if st == 2:
            status[a] = 2
        elif st == 1:
            status[a] = 1
            K = hi - lo
            for k in range(K):
                Bc[k] = min(B[lo + k], Na[k, 0] * ub[a, 0] + Na[k, 1] * ub[a, 1] + Na[k, 2] * ub[a, 2])
            st, changed = _safe_one(u_hat[a], Na, Bc[:K], a_max, tol, out, zero, u0, inV, V, g, r, idx, cand, best)
            if st != 0:  # only by rounding: ub meets every capped row, within a_max
                out[0], out[1], out[2] = ub[a, 0], ub[a, 1], ub[a, 2]
                changed = True
        if changed:
            u[a, 0], u[a, 1], u[a, 2] = out[0], out[1], out[2]
    return u, status
