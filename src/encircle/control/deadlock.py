"""Deadlock detection and resolution (issue 12 item 5; docs/design.md §7 "Deadlocks").

Eq. 35 sums an attraction to the slot and a repulsion from neighbours; where they cancel, an agent stops
short of its slot with avoidance active: a symmetric swap (two agents head-on on one line), an N-way jam
(antipodal swaps through a common centre), a three-way jam. The paper's law has no term that breaks such a
balance, and noise breaks it only by chance.

The rule, evaluated by every agent on its own state (so it runs unchanged in the simulator and in one agent
process over MQTT; no agent needs another's memory):

* **detect** — an agent that tracks a slot, is farther than ``err_min_m`` from it, has not come
  ``progress_m`` closer to it within ``window_s`` (its best distance in the window), and has another agent
  within ``near_m`` (the avoidance range Rc) is *stuck*; the detection *fires*;
* **resolve** — for ``hold_s`` after it fired, the agent adds a tangential bias of ``bias_mps2`` to its
  nominal (tracking) command, perpendicular to the direction to its slot and always to the *right* of it
  (NED, seen from above: ``(−ĝ_e, ĝ_n)``). Every agent turns the same way, so two agents head-on pass each
  other left side to left side and an N-way jam turns into a roundabout, whatever the number of agents;
  the bias is part of the nominal command, so avoidance, the safety layer and the caps still act on it.
  It ends early when the agent comes within ``err_min_m`` of its slot.

:func:`deadlock_step` is the pure function (state in, state out, arrays ``(M,)``/``(M, 3)``);
:class:`DeadlockResolver` keeps one agent set's state between periods and counts the events for
``metrics.json`` (``deadlock``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DeadlockParams:
    """Constants of the rule (SI). ``near_m`` is the range within which another agent counts as a cause."""

    near_m: float
    err_min_m: float = 0.5
    window_s: float = 2.0
    progress_m: float = 0.25
    bias_mps2: float = 1.5
    hold_s: float = 2.0


@dataclass(frozen=True)
class DeadlockState:
    """Per agent ``(M,)``: the best distance to the slot in the current window (``best``, m), the time the
    window has run without progress (``stalled``, s) and the time left of a fired bias (``left``, s)."""

    best: np.ndarray
    stalled: np.ndarray
    left: np.ndarray

    @classmethod
    def fresh(cls, m: int) -> DeadlockState:
        return cls(np.full(m, np.inf), np.zeros(m), np.zeros(m))


def right_of(direction: np.ndarray) -> np.ndarray:
    """Unit vectors ``(M, 3)`` horizontal and to the right of the horizontal part of ``direction (M, 3)``
    (north → east, east → south); zero where that part is zero."""
    g = direction[:, :2]
    n = np.linalg.norm(g, axis=1)
    out = np.zeros((len(direction), 3))
    ok = n > 0
    out[ok, 0] = -g[ok, 1] / n[ok]
    out[ok, 1] = g[ok, 0] / n[ok]
    return out


def deadlock_step(
    p: DeadlockParams,
    state: DeadlockState,
    *,
    to_slot: np.ndarray,
    tracking: np.ndarray,
    crowded: np.ndarray | None,
    dt: float,
    crowded_fn=None,
) -> tuple[np.ndarray, DeadlockState, np.ndarray]:
    """One period of the rule for M agents: ``(bias (M, 3), new state, fired (M,) bool)``.

    ``to_slot (M, 3)``: slot − position (only the horizontal part is used); ``tracking (M,)``: agents with
    a slot; ``crowded (M,)``: another agent within ``p.near_m``. Instead of ``crowded`` a caller may pass
    ``crowded_fn(idx) -> (len(idx),) bool``, evaluated only for the agents whose window has run out (the
    neighbour search is then done for the few candidates, not every period for everyone).
    """
    dist = np.hypot(to_slot[:, 0], to_slot[:, 1])
    far = tracking & (dist > p.err_min_m)
    ref = np.where(np.isfinite(state.best), state.best, dist)  # a new window starts at the current distance
    progressed = far & (dist <= ref - p.progress_m)
    best = np.where(far, np.where(progressed, dist, ref), np.inf)
    biased = far & (state.left > 0)
    stalled = np.where(far & ~progressed & ~biased, state.stalled + dt, 0.0)
    due = np.nonzero(stalled >= p.window_s - 1e-9)[0]
    fired = np.zeros(len(dist), dtype=bool)
    if len(due):
        c = crowded[due] if crowded is not None else np.asarray(crowded_fn(due), dtype=bool)
        fired[due[c]] = True
    left = np.where(far, np.maximum(state.left - dt, 0.0), 0.0)
    left[fired] = p.hold_s
    stalled[due] = 0.0  # a new window, fired or not
    best[due] = dist[due]
    active = left > 0
    bias = np.zeros((len(dist), 3))
    if np.any(active):
        bias[active] = p.bias_mps2 * right_of(to_slot[active])
    return bias, DeadlockState(best, stalled, left), fired


class DeadlockResolver:
    """The rule for one set of agents (all of the simulator's, or one agent process's), with its state and
    counters: ``events`` (detections that fired), ``agents`` (distinct agents that fired) and
    ``bias_agent_s`` (agent-seconds flown with the bias)."""

    def __init__(self, params: DeadlockParams, period_s: float):
        self.p = params
        self.dt = period_s
        self.state: DeadlockState | None = None
        self.events = 0
        self.bias_agent_s = 0.0
        self._fired_rows: set[int] = set()

    def reset(self) -> None:
        self.state = None

    def counters(self) -> dict[str, float | int]:
        return {"events": self.events, "agents": len(self._fired_rows), "bias_agent_s": round(self.bias_agent_s, 6)}

    def bias(self, pos: np.ndarray, to_slot: np.ndarray, tracking: np.ndarray, neighbours=None) -> np.ndarray:
        """The bias ``(M, 3)`` of this period for the evaluated agents at ``pos (M, 3)``. ``neighbours``:
        what each agent received (``recv``, ``pos``; one agent over MQTT), or ``None`` when the M agents see
        each other (the simulator)."""
        m = len(pos)
        if self.state is None or len(self.state.best) != m:
            self.state = DeadlockState.fresh(m)

        def crowded(idx: np.ndarray) -> np.ndarray:
            return _crowded(idx, pos, self.p.near_m, neighbours)

        b, self.state, fired = deadlock_step(
            self.p, self.state, to_slot=to_slot, tracking=tracking, crowded=None, dt=self.dt, crowded_fn=crowded
        )
        n_fired = int(fired.sum())
        if n_fired:
            self.events += n_fired
            self._fired_rows.update(int(i) for i in np.nonzero(fired)[0])
        self.bias_agent_s += self.dt * int(np.count_nonzero(self.state.left > 0))
        return b


def _crowded(idx: np.ndarray, pos: np.ndarray, near: float, neighbours) -> np.ndarray:
    """Whether another agent is within ``near`` of each agent in ``idx`` (3-D)."""
    if neighbours is None:
        if len(pos) < 2:
            return np.zeros(len(idx), dtype=bool)
        from scipy.spatial import cKDTree

        d, _ = cKDTree(pos).query(pos[idx], k=2)
        return d[:, 1] <= near
    out = np.zeros(len(idx), dtype=bool)
    for k, i in enumerate(idx):
        sel = neighbours.recv == i
        if np.any(sel):
            out[k] = bool(np.min(np.linalg.norm(neighbours.pos[sel] - pos[i], axis=1)) <= near)
    return out
