"""One control period of an agent, as a chain of pure functions (docs/design.md §6).

    nominal_command  (Eq. 12 consensus for tracking agents, position hold for the others, altitude hold; × γ1)
      → [formation law of a baseline method, simulator only]
      → [deadlock bias: a tangential push for agents stuck away from their slots, control/deadlock.py]
      → avoidance filter (Eq. 5 summed, Eq. 35; or any AvoidanceFilter)
      → finalize       (acceleration cap, speed cap, Eq. 36 with tilt/thrust limits)

With ``avoidance.safety`` other than ``none`` the last step is instead (docs/design.md §3.2–3.3)::

      → priority allocation (avoidance first, the speed-capped tracking term scaled into what remains)
      → [braking barrier: minimal-intervention filter keeping every pair able to brake before Rs]
      → finalize without the speed cap (Eq. 36)

:func:`command_step` runs the chain. The simulator calls it for all N agents at once; an agent process
(over MQTT) calls the very same function with M = 1 and the neighbour states it received. Only the
way the neighbours' states arrive differs (:class:`SharedEdges` / no ``neighbours`` for the simulator's
perfect transport; :class:`ConsensusEdges` and :class:`Neighbours` for what an agent received).

The law's inputs are small frozen bundles of ``(M, 3)`` / ``(M,)`` arrays, passed by keyword, so two
arrays of the same shape cannot be swapped silently. Row i of every bundle is the same agent.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from encircle.control.attitude import AttitudeSetpoint, accel_to_attitude
from encircle.control.consensus import altitude_hold, consensus_accel
from encircle.control.deadlock import DeadlockResolver
from encircle.control.filters import AvoidanceFilter
from encircle.control.limits import clip_norm, speed_capped_accel
from encircle.frames import GRAVITY

if TYPE_CHECKING:
    from encircle.config.scenario import Scenario

#: bit of :attr:`Command.limited` set when the acceleration or speed cap limited the command
#: (bits 1, 2, 4 are the attitude limits of :mod:`encircle.control.attitude`)
LIMIT_ACCEL_OR_SPEED = 8


@dataclass(frozen=True)
class LawConfig:
    """Scalar constants of the law (SI; gains negative)."""

    gamma1: float
    alt_kp: float
    alt_kv: float
    accel_feedforward: bool
    a_max: float
    period: float
    mass: float
    max_tilt: float
    max_thrust: float
    hold_kp: float = -1.0  # position hold of non-tracking agents (reconnaissance hover)
    hold_kv: float = -1.5
    safety: str = "none"  # avoidance.safety: none (the paper's finalize) | priority | braking-barrier

    @classmethod
    def from_scenario(cls, scn: Scenario) -> LawConfig:
        """The law's constants from a scenario's ``control`` and ``vehicle`` sections."""
        c, v = scn.control, scn.vehicle
        return cls(
            gamma1=c.gamma1,
            alt_kp=c.altitude_kp,
            alt_kv=c.altitude_kv,
            accel_feedforward=c.target_accel_feedforward,
            a_max=v.max_accel_mps2,
            period=c.period_s,
            mass=v.mass_kg,
            max_tilt=float(np.deg2rad(v.max_tilt_deg)),
            max_thrust=v.thrust_to_weight * v.mass_kg * GRAVITY,
            safety=scn.avoidance.safety,
        )


@dataclass(frozen=True)
class OwnState:
    """The evaluated agents' own (measured) state: ``pos``, ``vel`` ``(M, 3)`` NED."""

    pos: np.ndarray
    vel: np.ndarray


@dataclass(frozen=True)
class FormationRef:
    """Formation offsets ϱ_i from the target and their first two time derivatives, ``(M, 3)`` each (Eq. 12)."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray


@dataclass(frozen=True)
class TargetRef:
    """The target state χ each agent uses (truth or an estimate): position, velocity, acceleration ``(M, 3)``."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray


@dataclass(frozen=True)
class Gains:
    """Eq. 12's gains per agent ``(M,)``: ``kp``, ``kv`` (negative) and the pinning gain ``pin`` (g_i)."""

    kp: np.ndarray
    kv: np.ndarray
    pin: np.ndarray


@dataclass(frozen=True)
class HoldRef:
    """Who tracks and where the others go.

    ``tracking (M,)`` bool: agents that run Eq. 12 (hunters with a target); the others (reconnaissance,
    hunters without an estimate, failsafe holds) fly a PD hold to ``pos (M, 3)`` with velocity
    feed-forward ``vel (M, 3)`` (or none). ``z_ref (M,)`` is everyone's altitude set-point.
    """

    tracking: np.ndarray
    pos: np.ndarray
    z_ref: np.ndarray
    vel: np.ndarray | None = None


@dataclass(frozen=True)
class ConsensusEdges:
    """Edges of the consensus graph with the neighbour state as each receiver has it. ``(E,)``/``(E, 3)``."""

    recv: np.ndarray
    w: np.ndarray
    nb_pos: np.ndarray
    nb_vel: np.ndarray
    nb_rho_p: np.ndarray
    nb_rho_v: np.ndarray


@dataclass(frozen=True)
class SharedEdges:
    """Edges of the consensus graph whose neighbour states are the evaluated agents' own rows (a perfect
    transport, as in the simulator): receiver ``recv (E,)``, source ``src (E,)``, weight ``w (E,)``."""

    recv: np.ndarray
    src: np.ndarray
    w: np.ndarray

    def gather(self, own: OwnState, formation: FormationRef) -> ConsensusEdges:
        s = self.src
        return ConsensusEdges(self.recv, self.w, own.pos[s], own.vel[s], formation.p[s], formation.v[s])


@dataclass(frozen=True)
class Neighbours:
    """Neighbour states the avoidance filter sees, one row per (receiver, neighbour) pair: ``recv (E,)``
    the receiver's row, ``pos``/``vel (E, 3)``; optionally the agents' indices, ``ids (E,)`` of the
    neighbours and ``own_ids (M,)`` of the receivers (they let the Hooke filter split coincident agents
    the same way on every agent)."""

    recv: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    ids: np.ndarray | None = None
    own_ids: np.ndarray | None = None


@dataclass(frozen=True)
class LawInputs:
    """Everything one period's law reads for M agents (``yaw (M,)`` is the held heading)."""

    own: OwnState
    formation: FormationRef
    target: TargetRef
    gains: Gains
    edges: ConsensusEdges | SharedEdges
    hold: HoldRef
    yaw: np.ndarray


@dataclass(frozen=True)
class Command:
    """The result of one period: the attitude set-point (its ``accel`` is the limited command) and the
    per-agent limit flags (attitude bits | :data:`LIMIT_ACCEL_OR_SPEED`)."""

    setpoint: AttitudeSetpoint
    limited: np.ndarray


def nominal_command(
    cfg: LawConfig,
    *,
    own: OwnState,
    formation: FormationRef,
    target: TargetRef,
    gains: Gains,
    edges: ConsensusEdges | SharedEdges,
    hold: HoldRef,
) -> np.ndarray:
    """``γ1 u^t`` for M agents ``(M, 3)``: Eq. 12 horizontally for tracking agents, a PD hold to
    ``hold.pos`` for the others, altitude hold vertically for all."""
    if isinstance(edges, SharedEdges):
        edges = edges.gather(own, formation)
    u = consensus_accel(own=own, formation=formation, gains=gains, target=target, edges=edges, feedforward=cfg.accel_feedforward)
    if not np.all(hold.tracking):
        other = ~hold.tracking
        ref_v = 0.0 if hold.vel is None else hold.vel[other, :2]
        u[other, :2] = cfg.hold_kp * (own.pos[other, :2] - hold.pos[other, :2]) + cfg.hold_kv * (own.vel[other, :2] - ref_v)
    u[:, 2] = altitude_hold(own.pos[:, 2], own.vel[:, 2], hold.z_ref, cfg.alt_kp, cfg.alt_kv)
    return cfg.gamma1 * u


def finalize(
    cfg: LawConfig, U: np.ndarray, vel: np.ndarray, yaw: np.ndarray, v_cap: float | None
) -> tuple[AttitudeSetpoint, np.ndarray]:
    """Acceleration cap, speed cap, then Eq. 36 (tilt/thrust limits). Returns the set-point and a mask
    of agents whose command was limited by the acceleration or speed cap."""
    U1, a_lim = clip_norm(U, cfg.a_max)
    U2, v_lim = speed_capped_accel(U1, vel, cfg.period, v_cap)
    sp = accel_to_attitude(U2, yaw, cfg.mass, cfg.max_tilt, cfg.max_thrust)
    return sp, a_lim | v_lim


#: ``formation_law(u_nominal, inputs) -> u``: a baseline method's own formation law replacing the
#: horizontal command of the tracking agents (APF, leader–follower)
FormationLaw = Callable[[np.ndarray, LawInputs], np.ndarray]


@dataclass(frozen=True)
class ControlLaw:
    """The chain of one period, built once per run (see :func:`command_step`). ``nominal`` and
    ``finalize`` are the reference functions of this module or their compiled twins (same signatures)."""

    cfg: LawConfig
    avoidance: AvoidanceFilter
    nominal: Callable[..., np.ndarray] = nominal_command
    finalize: Callable[..., tuple[AttitudeSetpoint, np.ndarray]] = finalize
    formation_law: FormationLaw | None = None
    deadlock: DeadlockResolver | None = None  # tangential bias for stuck agents (control/deadlock.py)
    safety: AvoidanceFilter | None = None  # the braking barrier (avoidance.safety: braking-barrier)


def command_step(law: ControlLaw, x: LawInputs, v_cap: float | None, neighbours: Neighbours | None = None) -> Command:
    """One control period for M agents: nominal → (formation law) → avoidance → caps and Eq. 36; with
    ``cfg.safety`` other than ``none``: → priority allocation → (safety filter) → Eq. 36.

    ``neighbours`` is what each agent's avoidance (and safety filter) sees; ``None`` means the M agents
    see each other (the simulator's perfect transport, :meth:`AvoidanceFilter.swarm`).
    """
    u = law.nominal(law.cfg, own=x.own, formation=x.formation, target=x.target, gains=x.gains, edges=x.edges, hold=x.hold)
    if law.formation_law is not None:
        u = law.formation_law(u, x)
    if law.deadlock is not None:  # part of the nominal command: avoidance and the caps act on it
        u = u + law.deadlock.bias(x.own.pos, x.target.p + x.formation.p - x.own.pos, x.hold.tracking, neighbours)
    u_track = u
    law.avoidance.set_speed_cap(v_cap)
    if neighbours is None:
        u = law.avoidance.swarm(u, x.own.pos, x.own.vel)
    else:
        nb = neighbours
        u = law.avoidance.edges(u, x.own.pos, x.own.vel, nb.recv, nb.pos, nb.vel, own_ids=nb.own_ids, nb_ids=nb.ids)
    if law.cfg.safety == "none":
        sp, capped = law.finalize(law.cfg, u, x.own.vel, x.yaw, v_cap)
    else:
        sp, capped = _finalize_priority(law, u_track, u, x, v_cap, neighbours)
    return Command(sp, (sp.limited + LIMIT_ACCEL_OR_SPEED * capped).astype(np.int8))


def _finalize_priority(
    law: ControlLaw, u_track: np.ndarray, u: np.ndarray, x: LawInputs, v_cap: float | None, neighbours: Neighbours | None
) -> tuple[AttitudeSetpoint, np.ndarray]:
    """Priority allocation of ``u = u_track + avoidance`` (:mod:`encircle.control.safety.allocation`), the
    safety filter where there is one (on the same neighbour states as the avoidance), then Eq. 36 with
    the acceleration cap only (the speed cap is in the allocation)."""
    from encircle.control.safety.allocation import priority_accel

    cfg = law.cfg
    U, capped = priority_accel(u_track, u - u_track, x.own.vel, cfg.a_max, cfg.period, v_cap, cap_the_sum=law.safety is not None)
    if law.safety is not None:
        law.safety.set_speed_cap(v_cap)
        U0 = U
        if neighbours is None:
            U = law.safety.swarm(U0, x.own.pos, x.own.vel)
        else:
            nb = neighbours
            U = law.safety.edges(U0, x.own.pos, x.own.vel, nb.recv, nb.pos, nb.vel, own_ids=nb.own_ids, nb_ids=nb.ids)
    sp, capped2 = law.finalize(cfg, U, x.own.vel, x.yaw, None)
    return sp, capped | capped2
