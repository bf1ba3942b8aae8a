"""Priority allocation of the acceleration budget (``avoidance.safety: priority``; docs/design.md §3.3).

The paper's law flies ``clip(γ1 u^t + γ2 Σ u^c, a_max)`` and then limits the speed (``finalize``): near
``Rs`` the spring's growth is cut off by the clip while the tracking term keeps its share, and the
speed cap projects the result again, so it can cancel a push that separates a pair. Here:

1. the avoidance part ``a_av = u − u_track`` (whatever the avoidance filter added to the nominal
   command) is clipped to ``a_max`` on its own — it gets the budget first;
2. the tracking part is clipped to ``a_max`` and gets the speed cap
   (:func:`~encircle.control.limits.speed_capped_accel`) on its own, as in the paper's ``finalize``: the
   cap limits what the formation asks for, never an avoidance push;
3. where the avoidance part is not zero, the capped tracking part is scaled by the largest
   ``s ∈ [0, 1]`` with ``|a_av + s u_track| ≤ a_max`` (instead of clipping the sum).

An agent that no neighbour pushes (``a_av = 0``) gets exactly the paper's command.
"""

from __future__ import annotations

import numpy as np

from encircle.control.limits import clip_norm, speed_capped_accel

try:
    from numba import njit

    _jit = njit(cache=True)
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is an optional extra
    HAVE_NUMBA = False

    def _jit(fn):
        return fn


def budget_scale(a: np.ndarray, t: np.ndarray, a_max: float) -> np.ndarray:
    """The largest ``s ∈ [0, 1]`` per row with ``|a + s t| ≤ a_max``, given ``|a| ≤ a_max`` (rows ``(N, 3)``)."""
    tt = np.einsum("ij,ij->i", t, t)
    at = np.einsum("ij,ij->i", a, t)
    aa = np.einsum("ij,ij->i", a, a)
    disc = np.maximum(at * at - tt * (aa - a_max * a_max), 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(tt > 0, (-at + np.sqrt(disc)) / tt, 1.0)
    return np.clip(s, 0.0, 1.0)


def priority_accel(
    u_track: np.ndarray,
    u_avoid: np.ndarray,
    vel: np.ndarray,
    a_max: float,
    period: float,
    v_cap: float | None,
    cap_the_sum: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Steps 1–3 of the module docstring: ``(U (N, 3), mask of agents whose command was limited)``.

    ``cap_the_sum``: apply the speed cap to the allocated sum instead of the tracking part alone — the
    order used under the braking barrier, which comes after this step, so that the barrier's push is
    the one the cap never touches (docs/design.md §3.3 gives the measurements behind both orders).
    Compiled (:func:`_priority_kernel`, one pass per agent) where numba is installed; :func:`priority_accel_np`
    is the numpy reference (the same numbers to rounding, ``tests/unit/test_safety_layer.py``)."""
    if not HAVE_NUMBA:
        return priority_accel_np(u_track, u_avoid, vel, a_max, period, v_cap, cap_the_sum)
    return _priority_kernel(
        np.ascontiguousarray(u_track, dtype=float), np.ascontiguousarray(u_avoid, dtype=float),
        np.ascontiguousarray(vel, dtype=float), float(a_max), float(period), 0.0 if v_cap is None else float(v_cap),
        v_cap is not None, bool(cap_the_sum), SPEED_CAP_HORIZON_S,
    )  # fmt: skip


#: the horizon of :func:`~encircle.control.limits.speed_capped_accel` (its default)
SPEED_CAP_HORIZON_S = 0.4


@_jit
def _clip3(x0, x1, x2, m):
    n = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    if n > m:
        k = m / n
        return x0 * k, x1 * k, x2 * k, True
    return x0, x1, x2, False


@_jit
def _priority_kernel(u_track, u_avoid, vel, a_max, period, v_cap, has_cap, cap_the_sum, horizon):
    """:func:`priority_accel_np` agent by agent (the same operations)."""
    N = u_track.shape[0]
    U = np.empty((N, 3))
    lim = np.zeros(N, dtype=np.bool_)
    h = max(horizon, period)
    for i in range(N):
        a0, a1, a2, la = _clip3(u_avoid[i, 0], u_avoid[i, 1], u_avoid[i, 2], a_max)
        t0, t1, t2, lt = _clip3(u_track[i, 0], u_track[i, 1], u_track[i, 2], a_max)
        lv = False
        if has_cap and not cap_the_sum:
            t0, t1, lv = _speed_cap(t0, t1, vel[i, 0], vel[i, 1], h, v_cap)
        s = 1.0
        if a0 != 0.0 or a1 != 0.0 or a2 != 0.0:
            tt = t0 * t0 + t1 * t1 + t2 * t2
            at = a0 * t0 + a1 * t1 + a2 * t2
            aa = a0 * a0 + a1 * a1 + a2 * a2
            if tt > 0:
                s = (-at + np.sqrt(max(at * at - tt * (aa - a_max * a_max), 0.0))) / tt
            s = min(max(s, 0.0), 1.0)
        u0, u1, u2 = a0 + s * t0, a1 + s * t1, a2 + s * t2
        if has_cap and cap_the_sum:
            u0, u1, lv = _speed_cap(u0, u1, vel[i, 0], vel[i, 1], h, v_cap)
        U[i, 0], U[i, 1], U[i, 2] = u0, u1, u2
        lim[i] = la or lt or lv or s < 1.0
    return U, lim


@_jit
def _speed_cap(u0, u1, v0, v1, h, v_max):
    """:func:`~encircle.control.limits.speed_capped_accel` for one agent's horizontal command."""
    p0, p1 = v0 + u0 * h, v1 + u1 * h
    n = np.sqrt(p0 * p0 + p1 * p1)
    if n > v_max:
        k = v_max / n
        return (p0 * k - v0) / h, (p1 * k - v1) / h, True
    return u0, u1, False


def priority_accel_np(
    u_track: np.ndarray,
    u_avoid: np.ndarray,
    vel: np.ndarray,
    a_max: float,
    period: float,
    v_cap: float | None,
    cap_the_sum: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`priority_accel` in numpy (the reference)."""
    a, a_lim = clip_norm(u_avoid, a_max)
    t, t_lim = clip_norm(u_track, a_max)
    if not cap_the_sum:
        t, v_lim = speed_capped_accel(t, vel, period, v_cap)
    s = budget_scale(a, t, a_max)
    s[~np.any(a != 0.0, axis=1)] = 1.0  # nobody pushes: the paper's finalize exactly
    U = a + s[:, None] * t
    if cap_the_sum:
        U, v_lim = speed_capped_accel(U, vel, period, v_cap)
    return U, a_lim | t_lim | v_lim | (s < 1.0)
