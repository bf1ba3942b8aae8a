"""The braking-barrier safety layer (``avoidance.safety: braking-barrier``; docs/design.md §3.2, §6).

A minimal-intervention filter ``u_safe = f(u_nominal, state)`` (Robotarium-style factory:
:func:`make_braking_barrier`) that runs after any method's avoidance and keeps every pair able to brake
before ``Rs``, given the braking acceleration ``a_b`` each agent can spare and the response lag
``t_lag`` (control period + attitude loop, :mod:`~encircle.control.safety.feasibility`).

Barrier (the double-integrator certificate of Wang, Ames & Egerstedt 2017, Eq. 12, as in
:mod:`encircle.control.baselines.cbf`, evaluated at the state ``t_lag`` ahead): for agent i and a
neighbour j, ``Δp = p_i − p_j``, ``d = |Δp|``, ``n = Δp / d``, ``Δv = v_i − v_j``, ``ḋ = n·Δv``,

    g = d + ḋ t_lag − ½ a_c t_lag² − Rs    (the gap when the command takes effect, worst case)
    h = φ(g) + ḋ − a_c t_lag               (h ≥ 0: the pair can still stop before Rs braking at a_b each)

where ``a_c`` (``lag_accel``, default ``2 a_max``) is the closing acceleration the pair may keep during
the lag: the commands already in flight (the attitude loop has not turned the thrust yet) can be
anything up to ``a_max`` each, so the prediction takes the worst case, not the current relative
velocity alone (with ``a_c = 0`` a pair whose nominal pulled it together got inside Rs:
``tests/unit/test_safety_layer.py``). ``a_c`` is constant over the lag, so ``ḣ`` has the same form as
without it,

with ``φ(g) = √(4 a_b g)`` for ``g ≥ g0`` (``min_gap``) and the line ``g √(4 a_b / g0)`` below it, so
that ``h < 0`` inside Rs and a pair that got there is pushed out. ``ḣ ≥ −γ h`` gives, with
``d̈ = n·(u_i − u_j) + (|Δv|² − ḋ²)/d``, one linear constraint in the inputs. It is split between the
two agents (each takes half, as in the decentralized certificates of Wang et al. §V), so every agent
solves its own problem from the states it has::

    min_u |u − û_i|²   s.t.   n_ij · u ≥ b_ij = ½ [ (−γ h − φ'(g) ḋ) / (1 + t_lag φ'(g)) − (|Δv|² − ḋ²)/d ]

for every neighbour j within the *barrier range* of the pair (below), with an
exact solution by :func:`~encircle.control.safety.project.project_agents` (at most 3 rows are active
in R³; compiled with numba where it is installed). An agent whose ``û_i`` meets all its
rows keeps it exactly. Where an agent's rows contradict each other (squeezed from opposite sides), its
problem gets an L1-penalized slack per row (weight ``slack_weight``) and is solved with OSQP, all such
agents in one sparse block-diagonal problem; counted as ``safety_infeasible`` when a slack is used. ``swarm`` (the simulator) and ``edges`` (one agent over MQTT,
with the neighbour states it received) build the same rows and give the same commands.

The layer is the last step that shapes the command: a projection longer than ``a_max`` is brought back
within it along the segment to the shortest command that meets the rows (:meth:`BrakingBarrier._within_a_max`),
so Eq. 36's norm clip after it never undoes a row.

Barrier range: a pair whose speeds are ``|v_i|, |v_j|`` can close at most at ``w = |v_i| + |v_j| + 2
a_max T`` during the next period; it needs a row iff ``d ≤ Rs + w (t_lag + T) + ½ a_c t_lag² + (w + a_c
t_lag)² / (4 a_b)`` (F1 with one more period and the worst-case lag). Only such pairs are built: the cost
follows the number of close pairs, not N².
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from encircle.control.filters import AvoidanceFilter
from encircle.control.safety.allocation import budget_scale
from encircle.control.safety.project import project_agents


@dataclass(frozen=True)
class BarrierParams:
    """Constants of the barrier (SI). ``a_brake``: braking each agent reserves (m/s²); ``lag``: response
    lag (s); ``period``: control period (s); ``a_max``: the acceleration cap (for the range)."""

    Rs: float
    a_brake: float
    lag: float
    period: float
    a_max: float
    gamma: float = 3.0  # 1/s, ḣ ≥ −γ h
    slack_weight: float = 1e3
    min_gap: float = 0.02  # m, g0: below it φ is linear (see the module docstring)
    tol: float = 1e-9
    lag_accel: float | None = None  # m/s², a_c: relative closing acceleration assumed during the lag; None: 2 a_max

    @property
    def a_lag(self) -> float:
        """``a_c``: the closing acceleration of a pair during the lag (the worst case ``2 a_max`` by default)."""
        return 2.0 * self.a_max if self.lag_accel is None else self.lag_accel

    def __post_init__(self) -> None:
        if not (self.Rs > 0 and self.a_brake > 0 and self.lag >= 0 and self.period > 0 and self.a_max > 0 and self.gamma > 0):
            raise ValueError(f"invalid barrier parameters {self}")


def barrier_range(w, prm: BarrierParams):
    """The distance within which a pair closing at up to ``w`` (m/s) needs a row (module docstring)."""
    t, ac = prm.lag, prm.a_lag
    wl = w + ac * t
    return prm.Rs + w * (prm.lag + prm.period) + 0.5 * ac * t * t + wl * wl / (4.0 * prm.a_brake)


def barrier_rows(
    dp: np.ndarray, dv: np.ndarray, prm: BarrierParams, id_sign: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows ``n · u_i ≥ b`` for edges with ``Δp = p_i − p_j``, ``Δv = v_i − v_j`` ``(E, 3)``: ``(n, b, h)``.
    ``id_sign (E,)``: ``sign(id_i − id_j)`` where the indices are known; it only matters for a pair at rest on
    each other (``Δp = Δv = 0``), which is pushed apart along x, the higher index towards +x, the lower
    towards −x, as the Hooke filter does (:func:`encircle.control.avoidance.coincident_direction`); without
    it both would get +x and move together."""
    d = np.sqrt(np.einsum("ij,ij->i", dp, dp))
    d_safe = np.maximum(d, 1e-9)
    n = dp / d_safe[:, None]
    zero = d == 0.0
    if zero.any():  # coincident: push along the relative velocity, else along ±x by the indices (odd in the pair)
        sv = np.sqrt(np.einsum("ij,ij->i", dv[zero], dv[zero]))
        sx = np.ones(int(zero.sum())) if id_sign is None else np.where(np.asarray(id_sign)[zero] >= 0, 1.0, -1.0)
        fallback = sx[:, None] * np.array([1.0, 0.0, 0.0])
        nz = np.where(sv[:, None] > 0, dv[zero] / np.maximum(sv, 1e-300)[:, None], fallback)
        n[zero] = nz
    ddot = np.einsum("ij,ij->i", n, dv)
    t, ac = prm.lag, prm.a_lag
    g = d + ddot * t - 0.5 * ac * t * t - prm.Rs  # the gap when the command takes effect (worst case)
    ddot_l = ddot - ac * t  # the closing speed then
    a, g0 = prm.a_brake, prm.min_gap
    root = np.sqrt(4.0 * a * np.maximum(g, g0))
    steep = g < g0  # below g0 (and inside Rs) φ continues as the line through 0: h < 0 there, the pair is pushed apart
    phi = np.where(steep, g * np.sqrt(4.0 * a / g0), root)
    dphi = np.where(steep, np.sqrt(4.0 * a / g0), 2.0 * a / root)
    h = phi + ddot_l
    # the tangential part |Δv|² − ḋ² over d; 0 for a coincident pair (n ∥ Δv there, and the difference
    # over d = 1e-9 would only amplify rounding)
    curv = np.where(zero, 0.0, (np.einsum("ij,ij->i", dv, dv) - ddot * ddot) / d_safe)
    lb = (-prm.gamma * h - dphi * ddot) / (1.0 + prm.lag * dphi) - curv
    return n, 0.5 * lb, h


class BrakingBarrier(AvoidanceFilter):
    """The safety layer as an :class:`~encircle.control.filters.AvoidanceFilter` (``swarm``/``edges``).

    ``pairs_within(pos, radius) -> (P, 2)`` finds the candidate pairs of ``swarm`` (a k-d tree by
    default; the simulator's numba path passes its compiled search). Counters (``metrics.json`` under
    ``avoidance``): ``safety_interventions`` (agent-periods whose command it changed), ``safety_infeasible``
    (agent-periods in which no command met every row, or none within ``a_max``: a slack was used, or the clip), ``safety_rows`` (rows built)."""

    name = "braking-barrier"

    def __init__(
        self,
        prm: BarrierParams,
        pairs_within: Callable[[np.ndarray, float], np.ndarray] | None = None,
        project: Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]] = project_agents,
        rows_kernel: Callable[..., tuple] | None = None,
    ):
        self.prm = prm
        self._pairs_within = pairs_within
        self._project = project
        self._rows_kernel = rows_kernel
        # compile (or load from numba's cache) now, not at the first intervention: an agent process in
        # lockstep must not stall mid-mission
        project(np.zeros((1, 3)), np.array([0, 1], dtype=np.int64), np.array([[1.0, 0.0, 0.0]]), np.array([1.0]), prm.tol)
        self.sensing_range = float(barrier_range(0.0, prm))  # grows with the speeds; see barrier_range
        self.interventions = 0
        self.infeasible = 0
        self.rows = 0
        self.last_min_h = np.inf

    def counters(self) -> dict[str, int]:
        return {"safety_interventions": self.interventions, "safety_infeasible": self.infeasible, "safety_rows": self.rows}

    # ------------------------------------------------------------------------------------------ entry points
    def swarm(self, u_nom, pos, vel):
        pos, vel = np.asarray(pos, float), np.asarray(vel, float)
        N = len(pos)
        if N < 2:
            return np.array(u_nom, dtype=float, copy=True)
        speed = np.sqrt(np.einsum("ij,ij->i", vel, vel))
        radius = float(barrier_range(2.0 * speed.max() + 2.0 * self.prm.a_max * self.prm.period, self.prm))
        if self._rows_kernel is not None:  # numba: pair search, rows and their test in one pass
            u = np.array(u_nom, dtype=float, copy=True)
            p = self.prm
            active, offsets, n, b, n_rows, min_h = self._rows_kernel(
                np.ascontiguousarray(pos), np.ascontiguousarray(vel), np.ascontiguousarray(u), radius,
                p.Rs, p.a_brake, p.lag, p.period, p.a_max, p.a_lag, p.gamma, p.min_gap, p.tol,
            )  # fmt: skip
            if n_rows:
                self.rows += int(n_rows)
                self.last_min_h = float(min_h)
            return self._project_active(u, active, offsets, n, b)
        if self._pairs_within is not None:
            pairs = np.asarray(self._pairs_within(pos, radius), dtype=np.intp).reshape(-1, 2)
        else:
            pairs = cKDTree(pos).query_pairs(radius, output_type="ndarray")
        i, j = pairs[:, 0], pairs[:, 1]
        recv = np.concatenate([i, j])
        src = np.concatenate([j, i])
        return self._filter(u_nom, pos, vel, speed, recv, pos[src], vel[src], np.sign(recv - src))

    def edges(self, u_nom, own_pos, own_vel, recv, nb_pos, nb_vel, own_ids=None, nb_ids=None):
        own_pos, own_vel = np.asarray(own_pos, float), np.asarray(own_vel, float)
        speed = np.sqrt(np.einsum("ij,ij->i", own_vel, own_vel))
        recv = np.asarray(recv, np.intp)
        id_sign = None
        if own_ids is not None and nb_ids is not None:
            id_sign = np.sign(np.asarray(own_ids)[recv] - np.asarray(nb_ids))
        return self._filter(u_nom, own_pos, own_vel, speed, recv, np.asarray(nb_pos, float), np.asarray(nb_vel, float), id_sign)

    # --------------------------------------------------------------------------------------------- the filter
    def _filter(self, u_nom, own_pos, own_vel, own_speed, recv, nb_pos, nb_vel, id_sign=None):
        prm = self.prm
        u = np.array(u_nom, dtype=float, copy=True)
        if len(recv) == 0:
            return u
        dp = own_pos[recv] - nb_pos
        dist = np.sqrt(np.einsum("ij,ij->i", dp, dp))
        nb_speed = np.sqrt(np.einsum("ij,ij->i", nb_vel, nb_vel))
        w = own_speed[recv] + nb_speed + 2.0 * prm.a_max * prm.period
        keep = dist <= barrier_range(w, prm)
        if not keep.any():
            return u
        recv, dp = recv[keep], dp[keep]
        n, b, h = barrier_rows(dp, own_vel[recv] - nb_vel[keep], prm, None if id_sign is None else id_sign[keep])
        self.rows += len(recv)
        self.last_min_h = float(h.min())
        slack = np.einsum("ij,ij->i", n, u[recv]) - b
        bad = slack < -prm.tol * (1.0 + np.abs(b))
        if not bad.any():
            return u
        is_active = np.zeros(len(u), dtype=bool)
        is_active[recv[bad]] = True
        active = np.flatnonzero(is_active)
        sel = np.flatnonzero(is_active[recv])
        sel = sel[np.argsort(recv[sel], kind="stable")]
        row_agent = np.searchsorted(active, recv[sel])
        offsets = np.searchsorted(row_agent, np.arange(len(active) + 1))
        return self._project_active(u, active, offsets.astype(np.int64), n[sel], b[sel])

    def _project_active(self, u, active, offsets, n, b):
        """``u`` with the agents ``active`` (those with a violated row; their rows ``n[offsets[a]:offsets[a +
        1]]``, ``b``) projected onto their rows: exactly, else the L1-penalized QP, then within ``a_max``."""
        if len(active) == 0:
            return u
        prm = self.prm
        n, b = np.ascontiguousarray(n), np.ascontiguousarray(b)
        u_act, ok, _ = self._project(np.ascontiguousarray(u[active]), offsets, n, b, prm.tol)
        if not ok.all():  # rows that contradict each other: the L1-penalized QP (OSQP) for those agents
            hard = np.flatnonzero(~ok)
            row_agent = np.repeat(np.arange(len(active)), np.diff(offsets))
            rows = np.isin(row_agent, hard)
            u_hard, used_slack = _solve_blocks(u[active[hard]], np.searchsorted(hard, row_agent[rows]), n[rows], b[rows], prm)
            u_act[hard] = u_hard
            self.infeasible += int(used_slack.sum())
        u_act = self._within_a_max(u_act, ok, offsets, n, b)
        u[active] = u_act
        self.interventions += len(active)
        return u

    def _within_a_max(self, u_act, ok, offsets, n, b):
        """The barrier's command within the acceleration cap, so that nothing after the layer re-clips it
        (Eq. 36's step clips the norm to ``a_max``, which could undo a row). For an agent whose projection
        ``u*`` is longer than ``a_max``: ``u0``, the shortest command meeting its rows (the projection of
        0); if ``|u0| ≤ a_max`` the point of the segment ``[u0, u*]`` (inside the rows: both ends are) on
        the sphere ``|u| = a_max``, else ``u0`` (no command within the cap meets every row: counted in
        ``safety_infeasible``, the caller clips it)."""
        a_max = self.prm.a_max
        over = np.flatnonzero(ok & (np.einsum("ij,ij->i", u_act, u_act) > (a_max * (1.0 + 1e-9)) ** 2))
        if len(over) == 0:
            return u_act
        lo, hi = offsets[over], offsets[over + 1]
        cnt = hi - lo
        rows = np.repeat(lo - np.cumsum(cnt) + cnt, cnt) + np.arange(cnt.sum())
        offs = np.concatenate([[0], np.cumsum(cnt)]).astype(np.int64)
        u0, ok0, _ = self._project(
            np.zeros((len(over), 3)), offs, np.ascontiguousarray(n[rows]), np.ascontiguousarray(b[rows]), self.prm.tol
        )
        fits = ok0 & (np.einsum("ij,ij->i", u0, u0) <= a_max * a_max)
        seg = u_act[over] - u0
        lam = budget_scale(np.where(fits[:, None], u0, 0.0), seg, a_max)
        out = u_act.copy()
        out[over] = np.where(fits[:, None], u0 + lam[:, None] * seg, u0)
        self.infeasible += int((~fits).sum())
        return out


def _solve_blocks(u_hat: np.ndarray, row_agent: np.ndarray, n: np.ndarray, b: np.ndarray, prm: BarrierParams):
    """``min Σ_a |u_a − û_a|² + 2 w Σ_k s_k`` s.t. ``n_k · u_{a(k)} + s_k ≥ b_k``, ``s_k ≥ 0``: one block per
    agent, stacked into one sparse OSQP problem. Returns ``(u (A, 3), slack used per agent (A,) bool)``."""
    import osqp

    A_n, K = len(u_hat), len(b)
    nv = 3 * A_n + K
    P = sp.diags(np.concatenate([np.ones(3 * A_n), np.zeros(K)]), format="csc")
    q = np.concatenate([-u_hat.ravel(), np.full(K, prm.slack_weight)])
    rows = np.concatenate([np.repeat(np.arange(K), 3), np.arange(K), K + np.arange(K)])
    cols = np.concatenate([(3 * row_agent[:, None] + np.arange(3)).ravel(), 3 * A_n + np.arange(K), 3 * A_n + np.arange(K)])
    vals = np.concatenate([n.ravel(), np.ones(K), np.ones(K)])
    A = sp.csc_matrix((vals, (rows, cols)), shape=(2 * K, nv))
    lo = np.concatenate([b, np.zeros(K)])
    hi = np.full(2 * K, np.inf)
    new_api = int(str(osqp.__version__).split(".")[0]) >= 1
    polish = {"polishing": True} if new_api else {"polish": True}
    prob = osqp.OSQP()
    prob.setup(P, q, A, lo, hi, verbose=False, eps_abs=1e-7, eps_rel=1e-7, max_iter=4000, **polish)
    res = prob.solve(raise_error=False) if new_api else prob.solve()
    x = np.asarray(res.x, dtype=float)
    if x.shape != (nv,) or not np.all(np.isfinite(x)):
        return u_hat.copy(), np.ones(A_n, dtype=bool)  # the solver failed: keep the command, count it
    s = x[3 * A_n :]
    used = np.zeros(A_n, dtype=bool)
    np.logical_or.at(used, row_agent, s > 1e-6)
    return x[: 3 * A_n].reshape(A_n, 3), used


def make_braking_barrier(
    Rs: float, a_brake: float, lag: float, period: float, a_max: float, **kw
) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """Robotarium-style factory: ``f(u_nominal, pos, vel) -> u_safe`` for a swarm whose states everyone shares."""
    bb = BrakingBarrier(BarrierParams(Rs=Rs, a_brake=a_brake, lag=lag, period=period, a_max=a_max, **kw))
    return bb.swarm
