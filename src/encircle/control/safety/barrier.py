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

for every neighbour j within the *barrier range* of the pair (below), with an exact solution by
:func:`~encircle.control.safety.project.safe_commands` (at most 3 rows are active in R³; compiled with
numba where it is installed). An agent whose ``û_i`` meets all its rows keeps it exactly.

Squeezed agents (the backup cap). Where an agent's rows contradict each other — neighbours closing from
opposite sides, as in the 64-agent crossing jam of ``stress-antipodal-64-v3`` — no command meets them.
The agent's rows are then capped at what its *backup command* gives along each of them,

    b_k ← min(b_k, n_k · u_b),    u_b = −a_bk v_i / max(|v_i|, a_bk T)                    (backup cap)

(decelerate at ``a_bk`` — the whole braking, ``2 a_b`` ≤ ``a_max`` — along the own velocity; the backup
controller of the backup-set barriers of Gurriet et al. 2020 and Singletary et al. 2022, used here only as a
command known to exist, not to define ``h`` along its flow). ``u_b`` meets every
capped row, so the capped problem always has a solution, within ``a_max``; the agent takes the nearest
command to ``û_i`` that does at least what braking would do for every neighbour, and still meets every row
braking meets. It needs nothing but the agent's own velocity, so ``swarm`` and ``edges`` give the same
command. The earlier fallback, an L1-penalized slack solved by OSQP, compromised between opposite rows and
let the squeezed agents keep closing (``stress-antipodal-64-v3``: 122 pair-periods below Rs in 5 of 10
seeds, docs/design.md §7); counted as ``safety_capped`` (and in ``safety_infeasible``). An agent whose rows
have a solution but none within ``a_max`` (a pair already inside its margin) gets the shortest solution
scaled to ``a_max`` (``safety_infeasible``).

The layer is the last step that shapes the command: a projection longer than ``a_max`` is brought back
within it along the segment to the shortest command that meets the rows, so Eq. 36's norm clip after it
never undoes a row. ``swarm`` (the simulator) and ``edges`` (one agent over MQTT, with the neighbour states
it received) build the same rows and give the same commands.

Barrier range: a pair whose speeds are ``|v_i|, |v_j|`` can close at most at ``w = |v_i| + |v_j| + 2
a_max T`` during the next period; it needs a row iff ``d ≤ Rs + w (t_lag + T) + ½ a_c t_lag² + (w + a_c
t_lag)² / (4 a_b)`` (F1 with one more period and the worst-case lag). Only such pairs are built: the cost
follows the number of close pairs, not N².
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from encircle.control.avoidance import coincident_direction
from encircle.control.filters import AvoidanceFilter
from encircle.control.safety.project import safe_commands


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
    min_gap: float = 0.02  # m, g0: below it φ is linear (see the module docstring)
    tol: float = 1e-9
    lag_accel: float | None = None  # m/s², a_c: relative closing acceleration assumed during the lag; None: 2 a_max
    backup_accel: float | None = None  # m/s², a_bk: the backup's braking; None: min(a_max, 2 a_brake)

    @property
    def a_backup(self) -> float:
        """``a_bk``: the deceleration of the backup command (module docstring); by default the whole braking
        acceleration the vehicle gives (``a_brake`` is the half of it each agent reserves), at most ``a_max``."""
        return min(self.a_max, 2.0 * self.a_brake) if self.backup_accel is None else self.backup_accel

    @property
    def a_lag(self) -> float:
        """``a_c``: the closing acceleration of a pair during the lag (the worst case ``2 a_max`` by default)."""
        return 2.0 * self.a_max if self.lag_accel is None else self.lag_accel

    def __post_init__(self) -> None:
        if not (self.Rs > 0 and self.a_brake > 0 and self.lag >= 0 and self.period > 0 and self.a_max > 0 and self.gamma > 0):
            raise ValueError(f"invalid barrier parameters {self}")
        if not 0 < self.a_backup <= self.a_max:
            raise ValueError(f"backup_accel must be in (0, a_max]: {self}")


def backup_command(vel: np.ndarray, prm: BarrierParams) -> np.ndarray:
    """``u_b (M, 3)``: the backup command of agents with velocities ``vel (M, 3)`` — decelerate at ``a_bk``
    along the own velocity, ``−a_bk v / max(|v|, a_bk T)`` (an agent slower than ``a_bk T`` stops within the
    period). ``|u_b| ≤ a_bk ≤ a_max``; it needs nothing but the agent's own velocity."""
    a = prm.a_backup
    s = np.sqrt(np.einsum("ij,ij->i", vel, vel))
    return -a * vel / np.maximum(s, a * prm.period)[:, None]


def barrier_range(w, prm: BarrierParams):
    """The distance within which a pair closing at up to ``w`` (m/s) needs a row (module docstring)."""
    t, ac = prm.lag, prm.a_lag
    wl = w + ac * t
    return prm.Rs + w * (prm.lag + prm.period) + 0.5 * ac * t * t + wl * wl / (4.0 * prm.a_brake)


def barrier_rows(
    dp: np.ndarray,
    dv: np.ndarray,
    prm: BarrierParams,
    id_sign: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows ``n · u_i ≥ b`` for edges with ``Δp = p_i − p_j``, ``Δv = v_i − v_j`` ``(E, 3)``: ``(n, b, h)``,
    each agent taking half of the pair's constraint (``b = ½ lb``). ``id_sign (E,)``: ``sign(id_i − id_j)`` where the indices are known; it only
    matters for a pair at rest on each other (``Δp = Δv = 0``), which is pushed apart along x, the higher
    index towards +x, the lower towards −x, by the Hooke filter's rule
    (:func:`encircle.control.avoidance.coincident_direction`); without it both would get +x."""
    d = np.sqrt(np.einsum("ij,ij->i", dp, dp))
    d_safe = np.maximum(d, 1e-9)
    n = dp / d_safe[:, None]
    zero = d == 0.0
    for k in np.flatnonzero(zero):  # coincident (rare): along Δv, else ±x by the indices (odd in the pair)
        w = dv[k]
        sg = 0 if id_sign is None else int(np.sign(id_sign[k]))
        nx, ny, nz, resolved = coincident_direction(float(w[0]), float(w[1]), float(w[2]), float(np.sqrt(w @ w)), sg)
        n[k] = (nx, ny, nz) if resolved else (1.0, 0.0, 0.0)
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
    (agent-periods in which no command within ``a_max`` met every row), ``safety_capped`` (those of them whose rows
    contradicted each other: capped at the backup command) and ``safety_rows`` (rows built)."""

    name = "braking-barrier"

    def __init__(
        self,
        prm: BarrierParams,
        pairs_within: Callable[[np.ndarray, float], np.ndarray] | None = None,
        safe: Callable[..., tuple[np.ndarray, np.ndarray]] = safe_commands,
        rows_kernel: Callable[..., tuple] | None = None,
    ):
        self.prm = prm
        self._pairs_within = pairs_within
        self._safe = safe
        self._rows_kernel = rows_kernel
        # compile (or load from numba's cache) now, not at the first intervention: an agent process in
        # lockstep must not stall mid-mission
        one = np.array([[1.0, 0.0, 0.0]])
        safe(np.zeros((1, 3)), np.array([0, 1], dtype=np.int64), one, np.array([1.0]), one, prm.a_max, prm.tol)
        self.sensing_range = float(barrier_range(0.0, prm))  # grows with the speeds; see barrier_range
        self.interventions = 0
        self.infeasible = 0
        self.capped = 0
        self.rows = 0
        self.last_min_h = np.inf

    def counters(self) -> dict[str, int]:
        return {
            "safety_interventions": self.interventions,
            "safety_infeasible": self.infeasible,
            "safety_capped": self.capped,
            "safety_rows": self.rows,
        }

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
                np.ascontiguousarray(pos), np.ascontiguousarray(vel), np.ascontiguousarray(u), radius, p.Rs, p.a_brake, p.lag, p.period, p.a_max, p.a_lag, p.gamma, p.min_gap, p.tol,
            )  # fmt: skip
            if n_rows:
                self.rows += int(n_rows)
                self.last_min_h = float(min_h)
            return self._project_active(u, active, offsets, n, b, backup_command(vel[active], p))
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
        recv, dp, nb_vel = recv[keep], dp[keep], nb_vel[keep]
        n, b, h = barrier_rows(dp, own_vel[recv] - nb_vel, prm, None if id_sign is None else id_sign[keep])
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
        return self._project_active(u, active, offsets.astype(np.int64), n[sel], b[sel], backup_command(own_vel[active], prm))

    def _project_active(self, u, active, offsets, n, b, ub):
        """``u`` with the agents ``active`` (those with a violated row; their rows ``n[offsets[a]:offsets[a +
        1]]``, ``b``; their backup commands ``ub (A, 3)``) projected onto their rows exactly, then within
        ``a_max``; an agent whose rows contradict each other gets its rows capped at its backup command,
        ``b_k ← min(b_k, n_k · u_b)``, which meets every one of them (``safety_capped``); one whose rows no
        command within ``a_max`` meets gets the shortest solution scaled to ``a_max``; both are counted in
        ``safety_infeasible`` (module docstring; :func:`~encircle.control.safety.project.safe_commands`,
        compiled where numba is installed)."""
        if len(active) == 0:
            return u
        u_act, status = self._safe(
            np.ascontiguousarray(u[active]), offsets, np.ascontiguousarray(n), np.ascontiguousarray(b),
            np.ascontiguousarray(ub), self.prm.a_max, self.prm.tol,
        )  # fmt: skip
        self.infeasible += int(np.count_nonzero(status))
        self.capped += int(np.count_nonzero(status == 1))
        u[active] = u_act
        self.interventions += len(active)
        return u


def make_braking_barrier(
    Rs: float, a_brake: float, lag: float, period: float, a_max: float, **kw
) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """Robotarium-style factory: ``f(u_nominal, pos, vel) -> u_safe`` for a swarm whose states everyone shares."""
    bb = BrakingBarrier(BarrierParams(Rs=Rs, a_brake=a_brake, lag=lag, period=period, a_max=a_max, **kw))
    return bb.swarm
