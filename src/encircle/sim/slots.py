"""Slot assignment and formation offsets of every group over the mission's phases (docs/design.md §3.4, §6).

Vectorized across groups: a phase is compiled once (on entry) into slot-indexed arrays — the body-frame
offset ``o`` of every slot of every group, concatenated in group order, and each group's kind of
rotation — and each period computes all the offsets with a handful of numpy operations over the slots:
``ϱ = Rz(θ_g) o``, ``ϱ̇ = ω_g Rz'(θ_g) o``, ``ϱ̈ = −ω_g² ϱ`` (:func:`encircle.control.formations._rot`
with ψ̈ = 0), where per group ``(θ_g, ω_g)`` is ``(ω t, ω)`` for a rotating circle, the target's heading
``(ψ_T, ψ̇_T)`` for the target-relative formations and ``(0, 0)`` for world offsets. The only per-group
Python work is at a phase start: the phase's tables, and with ``assignment: optimal`` one
``linear_sum_assignment`` per group (:func:`encircle.control.formations.assign_slots`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from encircle.config.scenario import ArcBehindFormation, CircleFormation, LineBehindFormation, OffsetsFormation
from encircle.control import formations as F
from encircle.control.law import FormationRef
from encircle.sim.compiled import compiled
from encircle.sim.mission import Mission
from encircle.sim.targets import TargetSet, TargetTruth

_CIRCLE, _HEADING, _WORLD = 0, 1, 2


@dataclass(frozen=True)
class PhaseTable:
    """One phase's formations as arrays: per slot (groups concatenated in order) the body offset
    ``o (S, 2)``; per group its kind (circle / heading-relative / world) and circle rotation rate (rad/s)."""

    o: np.ndarray
    kind: np.ndarray
    omega: np.ndarray


def body_offsets(cfg, n: int) -> tuple[np.ndarray, int, float]:
    """A formation's n body-frame slots ``(n, 2)``, its kind and rotation rate (the terms of
    :func:`encircle.sim.mission.formation_offsets`, without the rotation)."""
    if isinstance(cfg, CircleFormation):
        ang = np.deg2rad(cfg.phase_deg) + 2 * np.pi * np.arange(n) / max(n, 1)  # formations.circle_offsets' slots
        o = cfg.radius_m * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        return o, _CIRCLE, float(np.deg2rad(cfg.rotation_deg_s))
    if isinstance(cfg, ArcBehindFormation):
        return F.arc_behind_body(n, cfg.radius_m, np.deg2rad(cfg.span_deg)), _HEADING, 0.0
    if isinstance(cfg, LineBehindFormation):
        return F.line_behind_body(n, cfg.distance_m, cfg.spacing_m, cfg.orientation), _HEADING, 0.0
    if isinstance(cfg, OffsetsFormation):
        o = np.array(cfg.offsets_m, dtype=float).reshape(-1, 2)
        return o, (_WORLD if cfg.frame == "world" else _HEADING), 0.0
    raise TypeError(f"unknown formation {cfg!r}")


class SlotBook:
    """Slot assignment and formation offsets of all groups over the phases.

    ``perm[g]``: the slot of each member of group g (member k takes slot ``perm[g][k]``);
    ``last_heading (M,)``: the targets' headings at the last call; ``phase``: the phase in force."""

    def __init__(self, mission: Mission):
        self.m = mission
        groups = mission.groups
        self.sizes = np.array([len(g.members) for g in groups], dtype=np.intp)
        self.start = np.concatenate([[0], np.cumsum(self.sizes)]).astype(np.intp)  # first slot of each group
        self.members = np.concatenate([g.members for g in groups]).astype(np.intp) if groups else np.empty(0, np.intp)
        self.slot_group = np.repeat(np.arange(len(groups)), self.sizes)
        self.group_target = np.array([g.target for g in groups], dtype=np.intp)
        self.sel = np.arange(len(self.members))  # global slot of each member (in self.members order)
        self.perm = [np.arange(n) for n in self.sizes]
        self.phase = -1
        self.targets = TargetSet(mission.targets)
        self.last_heading = self.targets.initial_heading.copy()
        self._starts = np.array([ph.t_start_s for ph in mission.scenario.phases], dtype=float)
        self._tables: dict[int, PhaseTable] = {}
        self._identity = np.array_equal(self.members, np.arange(mission.n))
        self._o, self._g = np.empty((0, 2)), np.empty(0, np.intp)

    def phase_at(self, t: float) -> int:
        """Index of the phase in force at t."""
        return max(int(np.searchsorted(self._starts, t + 1e-9, side="right")) - 1, 0)

    def phases_at(self, t: np.ndarray) -> np.ndarray:
        """:meth:`phase_at` of every time in ``t`` ``(K,)``, as int32."""
        t = np.asarray(t, dtype=float)
        return np.maximum(np.searchsorted(self._starts, t + 1e-9, side="right") - 1, 0).astype(np.int32)

    def speed_cap(self) -> float | None:
        """The current phase's speed cap (m/s), ``None`` where the phase sets none."""
        return self.m.scenario.phases[self.phase].speed_cap_mps

    def table(self, k: int) -> PhaseTable:
        """Phase k's formations as arrays (built on first use)."""
        if k not in self._tables:
            ph = self.m.scenario.phases[k]
            parts = [body_offsets(ph.formations[g.id], len(g.members)) for g in self.m.groups]
            o = np.concatenate([p[0] for p in parts]) if parts else np.empty((0, 2))
            self._tables[k] = PhaseTable(
                o, np.array([p[1] for p in parts], dtype=np.intp), np.array([p[2] for p in parts], dtype=float)
            )
        return self._tables[k]

    def offsets(self, t: float, tstates, pos_meas: np.ndarray, headings=None) -> FormationRef:
        """The formation offsets ϱ of all agents at t (zero for agents outside a group); at a phase start
        the slots are reassigned from the positions ``pos_meas`` (``phase.assignment``).

        ``tstates``: the target states the assignment uses — a :class:`TargetTruth` (its headings are
        used when it has them), an ``(M, 3)`` array of positions, or one ``(p, v, a)`` per target.
        ``headings``: ``(ψ (M,), ψ̇ (M,))`` to turn the target-relative formations by (a perception run:
        the estimated headings, :class:`~encircle.perception.fusion.HeadingEstimator`); else those of
        ``tstates``, else those of the mission's trajectories at t."""
        k = self.phase_at(t)
        new_phase = k != self.phase
        self.phase = k
        psi_g: np.ndarray | None
        psi_dot_g: np.ndarray | None
        if headings is not None:
            psi_g, psi_dot_g = (np.asarray(x, dtype=float) for x in headings)
        else:
            h = tstates if isinstance(tstates, TargetTruth) and tstates.psi is not None else self.targets.at(t, self.last_heading)
            psi_g, psi_dot_g = h.psi, h.psi_dot
        assert psi_g is not None and psi_dot_g is not None  # TargetSet.at gives the headings
        psi, psi_dot = psi_g, psi_dot_g
        self.last_heading = np.array(psi, dtype=float)
        if not len(self.members):
            z = np.zeros((self.m.n, 3))
            return FormationRef(z, z.copy(), z.copy())
        if new_phase:
            tab = self.table(k)
            theta, rate = self._angles(t, tab, psi, psi_dot)
            self._assign(k, self._rotate(tab.o, self.slot_group, theta, rate)[0], tstates, pos_meas)
            self._o, self._g = tab.o[self.sel], self.slot_group[self.sel]  # in member order
        return self.at_headings(t, psi, psi_dot)

    def at_headings(self, t: float, psi, psi_dot) -> FormationRef:
        """The offsets of the phase and slot assignment in force (the last :meth:`offsets` call), turned
        by the headings ``ψ, ψ̇ (M,)`` — e.g. the true ones for the metrics of a run whose law flies the
        estimated ones (docs/design.md §5). No reassignment, ``last_heading`` unchanged."""
        N = self.m.n
        if not len(self.members) or self.phase < 0:
            z = np.zeros((N, 3))
            return FormationRef(z, z.copy(), z.copy())
        theta, rate = self._angles(t, self.table(self.phase), np.asarray(psi, float), np.asarray(psi_dot, float))
        p, v, a = self._rotate(self._o, self._g, theta, rate)
        if self._identity:  # every agent in a group, in index order: the member arrays are the agents'
            return FormationRef(p, v, a)
        rp, rv, ra = np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3))
        idx = self.members
        rp[idx], rv[idx], ra[idx] = p, v, a
        return FormationRef(rp, rv, ra)

    def _angles(self, t: float, tab: PhaseTable, psi: np.ndarray, psi_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per group the angle θ_g and rate ω_g its formation turns by (module docstring)."""
        tg = self.group_target
        theta = np.where(tab.kind == _CIRCLE, tab.omega * t, np.where(tab.kind == _HEADING, psi[tg], 0.0))
        rate = np.where(tab.kind == _CIRCLE, tab.omega, np.where(tab.kind == _HEADING, psi_dot[tg], 0.0))
        return theta, rate

    @staticmethod
    def _rotate(o: np.ndarray, group: np.ndarray, theta: np.ndarray, rate: np.ndarray):
        """``(ϱ, ϱ̇, ϱ̈)`` ``(S, 3)`` of body offsets ``o (S, 2)`` whose groups turn by ``theta`` at ``rate``:
        ``o Rᵀ``, ``ω o R'ᵀ``, ``0 · o R'ᵀ − ω² o Rᵀ`` (the arithmetic of ``formations._rot``)."""
        fast = compiled(len(o))
        if fast is not None:  # one pass over the slots, the same arithmetic (encircle.kernels.glue)
            return fast.fast_rotate(o, group, np.cos(theta), np.sin(theta), rate)
        c, s, w = np.cos(theta)[group], np.sin(theta)[group], rate[group]
        o0, o1 = o[:, 0], o[:, 1]
        S = len(o)
        p, v, a = np.zeros((S, 3)), np.zeros((S, 3)), np.zeros((S, 3))
        p0, p1 = o0 * c - o1 * s, o0 * s + o1 * c
        d0 = -(o0 * s) - o1 * c  # o R'ᵀ; its second column is p0
        w2 = w * w
        p[:, 0], p[:, 1] = p0, p1
        v[:, 0], v[:, 1] = w * d0, w * p0
        a[:, 0], a[:, 1] = 0.0 * d0 - w2 * p0, 0.0 * p0 - w2 * p1
        return p, v, a

    def _assign(self, k: int, p: np.ndarray, tstates, pos_meas: np.ndarray) -> None:
        """Phase k's slots from the positions (one assignment problem per group; none for ``given``)."""
        method = self.m.scenario.phases[k].assignment
        if method == "given":
            self.perm = [np.arange(n) for n in self.sizes]
            self.sel = np.arange(len(self.members))
            return
        tp = _target_positions(tstates)
        slots = p + tp[self.group_target][self.slot_group]
        for gi, g in enumerate(self.m.groups):  # at a phase start only
            a, b = self.start[gi], self.start[gi + 1]
            self.perm[gi] = F.assign_slots(pos_meas[g.members], slots[a:b], method)
        self.sel = np.concatenate([self.start[gi] + pm for gi, pm in enumerate(self.perm)]).astype(np.intp)


def _target_positions(tstates) -> np.ndarray:
    if isinstance(tstates, TargetTruth):
        return tstates.p
    if isinstance(tstates, np.ndarray):
        return tstates.reshape(-1, 3)
    return np.array([s[0] for s in tstates], dtype=float).reshape(-1, 3)
