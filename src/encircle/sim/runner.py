"""The simulator's control loop (docs/design.md §6). One period k, at t = kT (20 Hz by default):

1. **targets** — the true target states at t;
2. **sense** — every agent measures its own state (noise models) and shares it; the in-process
   transport is perfect: everyone receives every state of the same period;
3. **references** — the target state χ each agent uses (truth, a ``target_estimator``, or the
   reconnaissance estimate of the perception loop) and where non-tracking agents hold;
4. **formation** — slots assigned at a phase start, the formation offsets ϱ of every group (with
   perception: turned by the *estimated* target headings and assigned on the estimated positions; the
   metrics' slots keep the true target position and heading, docs/design.md §5);
5. **command** — :func:`~encircle.control.law.command_step`: nominal law → avoidance → caps and
   Eq. 36 (timed: the computation time of the control law); the very function an agent process runs;
6. **record** — the distance check of the true state (full rate) and the log row (log rate);
7. **vehicle** — the vehicle model advances one period.

The per-period path has no Python loop over agents, pairs, groups or targets: the targets' states and
headings come from :class:`~encircle.sim.targets.TargetSet` (one numpy pass per kind of trajectory), the
formation offsets of every group from :class:`~encircle.sim.slots.SlotBook` (slot-indexed arrays), the
metrics from the :class:`~encircle.sim.recorder.Recorder` (swarm-wide arrays). Per-group Python work is
left only at a phase start (the phase's tables, the optimal assignment's solver per group) and in the
reconnaissance loop (per detection).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from encircle.config.scenario import Scenario
from encircle.control.law import Gains, HoldRef, LawInputs, OwnState, SharedEdges, TargetRef, command_step
from encircle.dynamics.base import SwarmState
from encircle.sim.compiled import compiled
from encircle.sim.law_setup import build_control_law
from encircle.sim.log import SimResult
from encircle.sim.mission import Mission, build_mission
from encircle.sim.recorder import Recorder
from encircle.sim.sensors import OwnStateSensor
from encircle.sim.slots import SlotBook
from encircle.sim.targets import TargetSet, TargetTruth

#: ``target_estimator(t, state, truth_states) -> (chi_p, chi_v, chi_a)``, each ``(N, 3)``; ``truth_states``
#: is one ``(p, v, a)`` per target
TargetEstimator = Callable[[float, SwarmState, list], tuple[np.ndarray, np.ndarray, np.ndarray]]


class References:
    """Step 3 of a period: the target state χ each agent uses and the hold references.

    By default every agent uses the true state of its target. A ``target_estimator`` replaces χ. With a
    ``perception`` section the reconnaissance agents fly their observation references and, when
    ``perception.hunters_use_estimate``, the hunters use the filtered estimate; a hunter without one
    holds where it was when it lost its target.
    """

    def __init__(self, scn: Scenario, m: Mission, rng: np.random.Generator, target_estimator: TargetEstimator | None):
        self.scn, self.m, self.estimator = scn, m, target_estimator
        self.tgt = np.where(m.target_of >= 0, m.target_of, 0)
        self.hold_pos, self.hold_vel = m.start_pos.copy(), np.zeros_like(m.start_pos)
        self.tracking = m.hunter.copy()
        self.perception = None
        self.headings: tuple[np.ndarray, np.ndarray] | None = None  # estimated (ψ, ψ̇) per target: the law's formation
        self.target_p: np.ndarray | None = None  # estimated target positions (M, 3): the slot assignment
        if scn.perception is not None:
            from encircle.sim.perception_loop import PerceptionLoop

            self.perception = PerceptionLoop(scn, m, np.random.default_rng(rng.integers(2**63)))

    def __call__(self, k: int, t: float, state: SwarmState, truth: TargetTruth, p_meas: np.ndarray) -> tuple[TargetRef, HoldRef]:
        m, i = self.m, self.tgt
        fast = compiled(len(i))
        chi = (
            TargetRef(*fast.fast_gather3(truth.p, truth.v, truth.a, i)) if fast else TargetRef(truth.p[i], truth.v[i], truth.a[i])
        )
        if self.perception is not None:
            chi = self._perceive(k, t, state, truth, p_meas) or chi
        elif self.estimator is not None:
            chi = TargetRef(*self.estimator(t, state, truth.states))
        return chi, HoldRef(self.tracking, self.hold_pos, m.z_ref, self.hold_vel)

    def _perceive(self, k, t, state, truth, p_meas) -> TargetRef | None:
        m = self.m
        loop = self.perception
        assert loop is not None and truth.psi is not None  # called only with a perception section, on TargetSet.at
        e_p, e_v, e_a, have, ref_p, ref_v = loop.step(k, t, state, truth.states, list(truth.psi))
        recon = ~m.hunter
        self.hold_pos[recon], self.hold_vel[recon] = ref_p[recon], ref_v[recon]
        if not loop.cfg.hunters_use_estimate:  # the scenario's perception section
            return None
        self.headings, self.target_p = (loop.est_psi.copy(), loop.est_psi_dot.copy()), loop.est_target_p.copy()
        newly_idle = m.hunter & self.tracking & ~have
        self.hold_pos[newly_idle] = p_meas[newly_idle]  # lost the target: hold where we are
        self.tracking = m.hunter & have
        return TargetRef(e_p, e_v, e_a)


def simulate(
    scn: Scenario,
    progress: Callable[[int, int], None] | None = None,
    mission: Mission | None = None,
    target_estimator: TargetEstimator | None = None,
    initial_velocity: np.ndarray | None = None,
) -> SimResult:
    """Run a scenario (the periods of the module docstring); deterministic for ``scn.seed``."""
    wall0 = time.perf_counter()
    m = mission or build_mission(scn)
    rng = np.random.default_rng(scn.seed)
    T = scn.control.period_s
    K = int(round(scn.duration_s / T))
    law = build_control_law(scn, m)
    sensor = OwnStateSensor(scn.noise, m.n, rng, T, prefetch=True)  # large swarms: next period's noise drawn beside
    book = SlotBook(m)
    refs = References(scn, m, rng, target_estimator)
    rec = Recorder(scn, m, K)
    gains, edges = Gains(m.kp, m.kv, m.pin), SharedEdges(m.edges.recv, m.edges.src, m.edges.w)
    state = SwarmState.at_rest(m.start_pos, m.yaw)
    if initial_velocity is not None:
        state.vel[:] = initial_velocity
    targets = TargetSet(m.targets)
    m.vehicle.reset()
    try:
        rec = _periods(K, T, m, law, sensor, book, refs, rec, gains, edges, state, targets, progress)
    finally:
        sensor.close()
        targets.close()
    extra: dict[str, object] = {} if refs.perception is None else {"perception": refs.perception}
    if law.deadlock is not None:
        extra["deadlock"] = law.deadlock.counters()
    return rec.result(time.perf_counter() - wall0, extra)


def _periods(K, T, m, law, sensor, book, refs, rec, gains, edges, state, targets, progress) -> Recorder:
    """The K periods of :func:`simulate` (the module docstring's steps)."""
    last_psi = targets.initial_heading.copy()
    for k in range(K):
        t = k * T
        truth = targets.at(t, last_psi)  # 1
        if k + 1 < K:
            targets.prefetch((k + 1) * T)  # the next period's, on a helper thread (large sets only)
        last_psi = truth.psi if truth.psi is not None else last_psi
        p_meas, v_meas = sensor.measure_pv(state.pos, state.vel)  # 2 (the attitude's noise is drawn, not used)
        target, hold = refs(k, t, state, truth, p_meas)  # 3
        if refs.headings is None:  # 4
            formation = metric_formation = book.offsets(t, truth, p_meas)
        else:  # perception: the law's formation from the estimates only; the metrics' slots turn by the truth
            formation = book.offsets(t, refs.target_p, p_meas, headings=refs.headings)
            metric_formation = book.at_headings(t, truth.psi, truth.psi_dot)
        c0 = time.perf_counter()  # 5
        x = LawInputs(OwnState(p_meas, v_meas), formation, target, gains, edges, hold, m.yaw)
        cmd = command_step(law, x, book.speed_cap())
        rec.period(k, t, state, cmd, truth, metric_formation, book.phase, time.perf_counter() - c0)  # 6
        v0 = time.perf_counter()
        state, info = m.vehicle.step(state, cmd.setpoint, T)  # 7
        rec.vehicle(info, time.perf_counter() - v0)
        if progress is not None:
            progress(k + 1, K)
    return rec
