"""Scenario → Mission: every array the control loop needs, built once (docs/design.md §6)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from encircle.config.scenario import (
    ArcBehindFormation,
    CircleFormation,
    CircleTraj,
    ConstantVelocityTraj,
    LineBehindFormation,
    OffsetsFormation,
    Scenario,
    SmoothRandomTraj,
    StaticTraj,
    WaypointsTraj,
    group_graph,
)
from encircle.control import formations as F
from encircle.control.filters import AvoidanceFilter
from encircle.control.gains import design_gains
from encircle.control.graph import EdgeList, pinned_laplacian
from encircle.dynamics import PointMass, RigidBody, RigidBodyParams
from encircle.dynamics.base import VehicleModel
from encircle.sim import targets as T


def build_trajectory(cfg) -> T.Trajectory:
    if isinstance(cfg, StaticTraj):
        return T.Static(np.array(cfg.position_m), initial_heading=np.deg2rad(cfg.heading_deg))
    if isinstance(cfg, ConstantVelocityTraj):
        return T.ConstantVelocity(np.array(cfg.start_m), np.array(cfg.velocity_mps), cfg.t0_s)
    if isinstance(cfg, CircleTraj):
        return T.Circle(np.array(cfg.center_m), cfg.radius_m, cfg.speed_mps, np.deg2rad(cfg.phase_deg), cfg.clockwise)
    if isinstance(cfg, WaypointsTraj):
        return T.Waypoints(np.array(cfg.points_m), cfg.speed_mps, cfg.loop, cfg.t0_s)
    if isinstance(cfg, SmoothRandomTraj):
        return T.SmoothRandom(
            np.array(cfg.start_m),
            np.array(cfg.mean_velocity_mps),
            cfg.wander_speed_mps,
            cfg.seed,
            min_period_s=cfg.min_period_s,
            max_period_s=cfg.max_period_s,
        )
    raise TypeError(f"unknown trajectory {cfg!r}")


def formation_offsets(cfg, n: int, t: float, psi: float, psi_dot: float) -> F.Offsets:
    """Offsets of one group's n slots at time t (target heading ψ_T, rate ψ̇_T)."""
    if isinstance(cfg, CircleFormation):
        return F.circle_offsets(n, cfg.radius_m, t, np.deg2rad(cfg.phase_deg), np.deg2rad(cfg.rotation_deg_s))
    if isinstance(cfg, ArcBehindFormation):
        return F.heading_relative_offsets(F.arc_behind_body(n, cfg.radius_m, np.deg2rad(cfg.span_deg)), psi, psi_dot)
    if isinstance(cfg, LineBehindFormation):
        return F.heading_relative_offsets(F.line_behind_body(n, cfg.distance_m, cfg.spacing_m, cfg.orientation), psi, psi_dot)
    if isinstance(cfg, OffsetsFormation):
        o = np.array(cfg.offsets_m, dtype=float)
        if cfg.frame == "world":
            return F.world_offsets(o)
        return F.heading_relative_offsets(o, psi, psi_dot)
    raise TypeError(f"unknown formation {cfg!r}")


@dataclass
class Group:
    id: str
    target: int  # index into Mission.targets
    members: np.ndarray  # global agent indices, in the group's order
    kp: float
    kv: float
    gain_info: dict = field(default_factory=dict)


@dataclass
class Mission:
    scenario: Scenario
    ids: list[str]
    roles: np.ndarray  # (N,) str
    hunter: np.ndarray  # (N,) bool
    start_pos: np.ndarray  # (N, 3) NED
    yaw: np.ndarray  # (N,)
    z_ref: np.ndarray  # (N,)
    group_of: np.ndarray  # (N,) group index or -1
    target_of: np.ndarray  # (N,) target index or -1
    groups: list[Group]
    target_ids: list[str]
    targets: list[T.Trajectory]
    edges: EdgeList
    pin: np.ndarray  # (N,) g_i
    kp: np.ndarray  # (N,)
    kv: np.ndarray  # (N,)
    avoidance: AvoidanceFilter
    vehicle: VehicleModel
    safety: AvoidanceFilter | None = None  # the braking barrier (avoidance.safety: braking-barrier)

    @property
    def n(self) -> int:
        return len(self.ids)


def make_vehicle(scn: Scenario) -> VehicleModel:
    v = scn.vehicle
    if v.model == "point_mass":
        return PointMass(v.mass_kg)
    cls = RigidBody
    if v.backend == "numba":
        from encircle.kernels import FastRigidBody as cls
    return cls(
        RigidBodyParams(
            mass=v.mass_kg,
            inertia=v.inertia_kgm2,
            attitude_hz=v.attitude_hz,
            dt=v.physics_dt_s,
            att_omega=v.attitude_omega_rad_s,
            att_zeta=v.attitude_zeta,
            motor_tau=v.motor_tau_s,
        )
    )


def make_avoidance(scn: Scenario) -> AvoidanceFilter:
    from encircle.sim.avoidance import make_filter

    return make_filter(scn)


def make_safety(scn: Scenario) -> AvoidanceFilter | None:
    from encircle.sim.avoidance import make_safety_filter

    return make_safety_filter(scn)


def build_mission(scn: Scenario) -> Mission:
    ids = [a.id for a in scn.agents]
    index = {a: k for k, a in enumerate(ids)}
    N = len(ids)
    roles = np.array([a.role for a in scn.agents])
    start = np.array([[a.start_m[0], a.start_m[1], -a.altitude_m] for a in scn.agents], dtype=float)
    yaw = np.deg2rad([a.yaw_deg for a in scn.agents]).astype(float)
    target_ids = [t.id for t in scn.targets]
    tindex = {t: k for k, t in enumerate(target_ids)}
    group_of = -np.ones(N, dtype=np.intp)
    target_of = -np.ones(N, dtype=np.intp)
    pin = np.zeros(N)
    kp = np.zeros(N)
    kv = np.zeros(N)
    groups, blocks = [], []
    for gi, g in enumerate(scn.groups):
        members = np.array([index[a] for a in g.agents], dtype=np.intp)
        W, gvec = group_graph(g)
        gc = scn.control.gains
        info = {}
        if gc.kp is None or gc.kv is None:  # gc.auto (the config gives both or neither)
            d = design_gains(pinned_laplacian(W, gvec), gc.eta, gc.tau)
            gkp, gkv = d.kp, d.kv
            info = {"eta": d.eta, "tau": d.tau, "phi": d.phi, "slowest_mode": d.slowest}
        else:
            gkp, gkv = gc.kp, gc.kv
        groups.append(Group(g.id, tindex[g.target], members, gkp, gkv, info))
        blocks.append((W, members))
        group_of[members] = gi
        target_of[members] = tindex[g.target]
        pin[members] = gvec
        kp[members] = gkp
        kv[members] = gkv
    return Mission(
        scenario=scn,
        ids=ids,
        roles=roles,
        hunter=roles == "hunter",
        start_pos=start,
        yaw=yaw,
        z_ref=start[:, 2].copy(),
        group_of=group_of,
        target_of=target_of,
        groups=groups,
        target_ids=target_ids,
        targets=[build_trajectory(t.trajectory) for t in scn.targets],
        edges=EdgeList.from_blocks(blocks),
        pin=pin,
        kp=kp,
        kv=kv,
        avoidance=make_avoidance(scn),
        vehicle=make_vehicle(scn),
        safety=make_safety(scn),
    )


def target_cues(scn: Scenario) -> np.ndarray:
    """The operator's designation of the targets: their start positions as the scenario *file* gives
    them (``start_m`` / ``position_m`` / the circle's start point / the first waypoint), ``(M, 2)``."""
    out = []
    for t in scn.targets:
        tr = t.trajectory
        if hasattr(tr, "start_m"):
            out.append(tr.start_m)
        elif hasattr(tr, "position_m"):
            out.append(tr.position_m)
        elif hasattr(tr, "points_m"):
            out.append(tr.points_m[0])
        else:  # circle
            a = math.radians(tr.phase_deg)
            out.append((tr.center_m[0] + tr.radius_m * math.cos(a), tr.center_m[1] + tr.radius_m * math.sin(a)))
    return np.array(out, float).reshape(-1, 2)
