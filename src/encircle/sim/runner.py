"""The control loop (DESIGN §6): truth → sense → share → law → avoidance → limits → Eq. 36 → vehicle.

Every control period (20 Hz by default):

1. each agent measures its own state (noise models) and shares it (a perfect in-process transport
   here: everyone receives every published state of the same period);
2. the targets' states χ (true states in the core simulator);
3. at a phase start, slots are assigned (given order or optimal);
4. the formation offsets ϱ of every group;
5. the law: :func:`~encircle.control.law.nominal_command` → avoidance filter → :func:`finalize`,
   timed as the computation time of the control law;
6. the vehicle model advances one period.

The per-period path has no Python loop over agents or pairs (only over groups and targets).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from encircle.config.scenario import Scenario
from encircle.control import formations as F
from encircle.control.law import ConsensusEdges, LawConfig, finalize, nominal_command
from encircle.control.methods import baseline_formation
from encircle.dynamics.base import SwarmState
from encircle.sim.mission import Mission, build_mission, formation_offsets, max_thrust
from encircle.sim.noise import OwnStateSensor


@dataclass
class SimLog:
    """Time series at the logging rate. Shapes: K records, N agents, M targets."""

    t: np.ndarray  # (K,)
    pos: np.ndarray  # (K, N, 3)
    vel: np.ndarray  # (K, N, 3)
    euler: np.ndarray  # (K, N, 3)
    cmd: np.ndarray  # (K, N, 3) limited acceleration command
    slot: np.ndarray  # (K, N, 3) absolute slot p_T + ϱ_ip (NaN for non-hunters)
    target_pos: np.ndarray  # (K, M, 3)
    target_vel: np.ndarray  # (K, M, 3)
    track_err: np.ndarray  # (K, N) horizontal tracking error (NaN for non-hunters)
    nn_dist: np.ndarray  # (K, N) 3-D distance to the nearest other quadrotor
    phase: np.ndarray  # (K,) phase index
    limited: np.ndarray  # (K, N) bit flags: 1 tilt, 2 thrust max, 4 thrust min, 8 accel/speed cap
    store_dir: str | None = None  # the .npy files when the log lives on disk (log.store)


@dataclass
class SimResult:
    mission: Mission
    log: SimLog
    control_time_s: np.ndarray  # (n_periods,) wall time of the control law per period
    max_attitude_step: np.ndarray  # (2,) largest |Δroll|, |Δpitch| between attitude-loop samples (rad)
    min_distance_m: float  # over all pairs and all periods (3-D), full rate
    collisions_rs: int  # pair-period events below Rs
    collisions_contact: int  # pair-period events below the contact distance
    min_pair: tuple[int, int] = (-1, -1)
    wall_time_s: float = 0.0
    extra: dict = field(default_factory=dict)


def law_config(scn: Scenario, mission: Mission) -> LawConfig:
    c, v = scn.control, scn.vehicle
    return LawConfig(
        gamma1=c.gamma1, alt_kp=c.altitude_kp, alt_kv=c.altitude_kv, accel_feedforward=c.target_accel_feedforward,
        a_max=v.max_accel_mps2, period=c.period_s, mass=v.mass_kg, max_tilt=np.deg2rad(v.max_tilt_deg),
        max_thrust=max_thrust(scn),
    )


class SlotBook:
    """Per-group slot assignment and formation offsets over the phases."""

    def __init__(self, mission: Mission):
        self.m = mission
        self.perm = [np.arange(len(g.members)) for g in mission.groups]
        self.phase = -1
        self.last_heading = [tr.initial_heading for tr in mission.targets]

    def phase_at(self, t: float) -> int:
        k = 0
        for i, ph in enumerate(self.m.scenario.phases):
            if t + 1e-9 >= ph.t_start_s:
                k = i
        return k

    def offsets(self, t: float, tstates, pos_meas: np.ndarray):
        """(ρp, ρv, ρa) each (N, 3) for all agents at t; reassigns slots at a phase start."""
        m = self.m
        N = m.n
        rp, rv, ra = np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3))
        k = self.phase_at(t)
        new_phase = k != self.phase
        self.phase = k
        ph = m.scenario.phases[k]
        headings = []
        for ti, tr in enumerate(m.targets):
            psi, psi_dot = tr.heading(t, self.last_heading[ti])
            self.last_heading[ti] = psi
            headings.append((psi, psi_dot))
        for gi, g in enumerate(m.groups):
            psi, psi_dot = headings[g.target]
            off = formation_offsets(ph.formations[g.id], len(g.members), t, psi, psi_dot)
            if new_phase:
                slots = tstates[g.target][0][None, :] + off.p
                self.perm[gi] = F.assign_slots(pos_meas[g.members], slots, ph.assignment)
            sel = self.perm[gi]
            rp[g.members] = off.p[sel]
            rv[g.members] = off.v[sel]
            ra[g.members] = off.a[sel]
        return rp, rv, ra


_LOG_FIELDS = {  # name: (per-record shape given N, M; dtype; fill)
    "t": (lambda N, M: (), np.float64, 0.0),
    "pos": (lambda N, M: (N, 3), np.float64, 0.0),
    "vel": (lambda N, M: (N, 3), np.float64, 0.0),
    "euler": (lambda N, M: (N, 3), np.float64, 0.0),
    "cmd": (lambda N, M: (N, 3), np.float64, 0.0),
    "slot": (lambda N, M: (N, 3), np.float64, np.nan),
    "target_pos": (lambda N, M: (M, 3), np.float64, 0.0),
    "target_vel": (lambda N, M: (M, 3), np.float64, 0.0),
    "track_err": (lambda N, M: (N,), np.float64, np.nan),
    "nn_dist": (lambda N, M: (N,), np.float64, 0.0),
    "phase": (lambda N, M: (), np.int32, 0),
    "limited": (lambda N, M: (N,), np.int8, 0),
}


def log_bytes(K: int, N: int, M: int) -> int:
    """Size of the in-memory log of K records."""
    return sum(K * int(np.prod(shape(N, M), dtype=np.int64)) * np.dtype(dt).itemsize for shape, dt, _ in _LOG_FIELDS.values())


def make_log(cfg, K: int, N: int, M: int) -> SimLog:
    """The run's time series: numpy arrays, or ``.npy`` files memory-mapped from ``cfg.dir`` (``log.store``).
    On disk, each record is written through the map as the run goes; the pages are the kernel's to write
    back and drop, so the process's own memory stays O(N) whatever the run's length."""
    store = cfg.store
    if store == "auto":
        store = "disk" if log_bytes(K, N, M) > cfg.max_memory_mb * 2**20 else "memory"
    if store == "memory":
        return SimLog(**{k: np.full((K, *shape(N, M)), fill, dtype=dt) for k, (shape, dt, fill) in _LOG_FIELDS.items()})
    import tempfile
    from pathlib import Path

    d = Path(cfg.dir) if cfg.dir else Path(tempfile.mkdtemp(prefix="encircle-log-"))
    d.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for k, (shape, dt, fill) in _LOG_FIELDS.items():
        a = np.lib.format.open_memmap(d / f"{k}.npy", mode="w+", dtype=dt, shape=(K, *shape(N, M)))
        if fill != 0:
            a[...] = fill
        arrays[k] = a
    return SimLog(**arrays, store_dir=str(d))


LARGE_SWARM = 2000  # above this many agents the distance check uses the numba spatial hash (if numba is there)
NEAREST_RADIUS_M = 10.0  # the hash search radius; beyond it an agent's nearest distance is found by the k-d tree


def nearest_and_close_pairs(pos: np.ndarray, Rs: float, contact: float) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Per agent: distance to and index of the nearest other agent; and the numbers of pairs closer than
    ``Rs`` and ``contact``. k-d tree (scipy) for small swarms; for large ones the numba spatial hash
    within ``NEAREST_RADIUS_M`` (an O(N) pass instead of a tree build per period), with the k-d tree
    only for agents that have nobody that close."""
    N = len(pos)
    if N > LARGE_SWARM:
        try:
            from encircle.kernels import fast_nearest_within, fast_pairs_within
        except ImportError:  # pragma: no cover - numba not installed
            fast_nearest_within = None
        if fast_nearest_within is not None:
            nn, nb = fast_nearest_within(pos, max(NEAREST_RADIUS_M, Rs, contact))
            far = ~np.isfinite(nn)
            if far.any():
                d, i = cKDTree(pos).query(pos[far], k=2)
                nn[far], nb[far] = d[:, 1], i[:, 1]
            n1 = n2 = 0
            if nn.min() < Rs:
                n1 = len(fast_pairs_within(pos, Rs))
                if nn.min() < contact:
                    n2 = len(fast_pairs_within(pos, contact))
            return nn, nb, n1, n2
    tree = cKDTree(pos)
    dd, ii = tree.query(pos, k=2)
    nn, nb = dd[:, 1], ii[:, 1]
    n1 = n2 = 0
    if nn.min() < Rs:
        n1 = len(tree.query_pairs(Rs, output_type="ndarray"))
        if nn.min() < contact:
            n2 = len(tree.query_pairs(contact, output_type="ndarray"))
    return nn, nb, n1, n2


def simulate(
    scn: Scenario,
    progress: Callable[[int, int], None] | None = None,
    mission: Mission | None = None,
    target_estimator=None,
    initial_velocity: np.ndarray | None = None,
) -> SimResult:
    """Run a scenario; deterministic for ``scn.seed``."""
    wall0 = time.perf_counter()
    m = mission or build_mission(scn)
    rng = np.random.default_rng(scn.seed)
    T = scn.control.period_s
    K = int(round(scn.duration_s / T))
    N, M = m.n, len(m.targets)
    dec = scn.log.decimation
    K_log = (K + dec - 1) // dec
    cfg = law_config(scn, m)
    nominal, fin = nominal_command, finalize
    if scn.avoidance.backend == "numba":
        from encircle.kernels import fast_finalize, fast_nominal_command

        nominal, fin = fast_nominal_command, fast_finalize
    sensor = OwnStateSensor(scn.noise, N, rng, T)
    book = SlotBook(m)
    state = SwarmState.at_rest(m.start_pos, m.yaw)
    if initial_velocity is not None:
        state.vel[:] = initial_velocity
    if hasattr(m.vehicle, "reset"):
        m.vehicle.reset()
    Rs = scn.avoidance.Rs_m
    contact = scn.metrics.contact_distance_m
    log = make_log(scn.log, K_log, N, M)
    ctl_time = np.zeros(K)
    max_att = np.zeros(2)
    min_d, min_pair = np.inf, (-1, -1)
    n_rs = n_contact = 0
    e = m.edges
    hunters = m.hunter
    tgt_idx = np.where(m.target_of >= 0, m.target_of, 0)
    perception = None
    if scn.perception is not None:
        from encircle.sim.perception_loop import PerceptionLoop

        perception = PerceptionLoop(scn, m, np.random.default_rng(rng.integers(2**63)))
    hold_pos = m.start_pos.copy()
    hold_vel = np.zeros_like(hold_pos)
    active = hunters.copy()
    last_heading = [tr.initial_heading for tr in m.targets]
    for k in range(K):
        t = k * T
        # truth about targets
        tstates = [tr.state(t) for tr in m.targets]
        tp = np.array([s[0] for s in tstates])
        tv = np.array([s[1] for s in tstates])
        ta = np.array([s[2] for s in tstates])
        # 1. sense + share (perfect transport)
        p_meas, v_meas, _ = sensor.measure(state.pos, state.vel, state.euler)
        # 2. target state χ each agent uses: truth, or the reconnaissance estimate
        chi_p, chi_v, chi_a = tp[tgt_idx], tv[tgt_idx], ta[tgt_idx]
        if perception is not None:
            headings = []
            for ti, tr in enumerate(m.targets):
                last_heading[ti] = tr.heading(t, last_heading[ti])[0]
                headings.append(last_heading[ti])
            e_p, e_v, e_a, have, ref_p, ref_v = perception.step(k, t, state, tstates, headings)
            recon = ~hunters
            hold_pos[recon], hold_vel[recon] = ref_p[recon], ref_v[recon]
            if scn.perception.hunters_use_estimate:
                chi_p, chi_v, chi_a = e_p, e_v, e_a
                newly_idle = hunters & active & ~have
                hold_pos[newly_idle] = p_meas[newly_idle]  # lost the target: hold where we are
                active = hunters & have
        elif target_estimator is not None:
            chi_p, chi_v, chi_a = target_estimator(t, state, tstates)
        # 3-4. slots
        rp, rv, ra = book.offsets(t, tstates, p_meas)
        # 5. the law, timed
        c0 = time.perf_counter()
        edges = ConsensusEdges(e.recv, e.w, p_meas[e.src], v_meas[e.src], rp[e.src], rv[e.src])
        u_nom = nominal(
            cfg, p_meas, v_meas, m.z_ref, active, m.kp, m.kv, m.pin, rp, rv, ra, chi_p, chi_v, chi_a, edges, hold_pos, hold_vel
        )
        if scn.method in ("apf", "leader-follower"):
            u_nom = baseline_formation(scn, m, u_nom, p_meas, v_meas, active, chi_p + rp, chi_v + rv, chi_a + ra, cfg.gamma1)
        v_cap = scn.phases[book.phase].speed_cap_mps
        if hasattr(m.avoidance, "set_speed_cap"):
            m.avoidance.set_speed_cap(v_cap)
        u = m.avoidance.swarm(u_nom, p_meas, v_meas)
        sp, capped = fin(cfg, u, v_meas, m.yaw, v_cap)
        ctl_time[k] = time.perf_counter() - c0
        # distances of the current true state (full rate)
        if N > 1:
            nn, nb, n1, n2 = nearest_and_close_pairs(state.pos, Rs, contact)
            j = int(np.argmin(nn))
            if nn[j] < min_d:
                min_d, min_pair = float(nn[j]), (j, int(nb[j]))
            n_rs += n1
            n_contact += n2
        else:
            nn = np.full(N, np.inf)
        if k % dec == 0:
            r = k // dec
            log.t[r] = t
            log.pos[r], log.vel[r], log.euler[r] = state.pos, state.vel, state.euler
            log.cmd[r] = sp.accel
            slot = tp[tgt_idx] + rp
            slot[~hunters] = np.nan
            log.slot[r] = slot
            log.target_pos[r], log.target_vel[r] = tp, tv
            err = np.hypot(state.pos[:, 0] - slot[:, 0], state.pos[:, 1] - slot[:, 1])
            log.track_err[r] = err
            log.nn_dist[r] = nn
            log.phase[r] = book.phase
            log.limited[r] = sp.limited + 8 * capped
        # 6. vehicle
        state, info = m.vehicle.step(state, sp, T)
        max_att = np.maximum(max_att, info.max_attitude_step)
        if progress is not None:
            progress(k + 1, K)
    if log.store_dir is not None:
        for k in _LOG_FIELDS:
            getattr(log, k).flush()
    extra = {}
    if perception is not None:
        extra["perception"] = perception
    return SimResult(
        mission=m, log=log, control_time_s=ctl_time, max_attitude_step=max_att, min_distance_m=min_d,
        collisions_rs=n_rs, collisions_contact=n_contact, min_pair=min_pair, wall_time_s=time.perf_counter() - wall0,
        extra=extra,
    )
