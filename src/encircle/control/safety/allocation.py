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
    the one the cap never touches (docs/design.md §3.3 gives the measurements behind both orders)."""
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
