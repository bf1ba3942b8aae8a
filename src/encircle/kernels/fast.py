"""Python-facing wrappers of the numba kernels, with the reference modules' signatures."""

from __future__ import annotations

import os
import time

# numba's OpenMP threads wait passively (sleep) between parallel regions instead of spinning: on a shared
# or oversubscribed machine a spinning waiter takes a core from the thread that does the serial work between
# kernels (measured: a 10,000-agent period 15× slower under a load of 28 on 2 cores). Set before the OpenMP
# runtime starts (the first parallel kernel); an explicit OMP_WAIT_POLICY is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba  # noqa: E402
import numpy as np

from encircle.control.attitude import AttitudeSetpoint
from encircle.control.avoidance import HookeParams, candidate_radius
from encircle.control.filters import HookeFilter
from encircle.control.law import (
    ConsensusEdges,
    FormationRef,
    Gains,
    HoldRef,
    LawConfig,
    OwnState,
    SharedEdges,
    TargetRef,
)
from encircle.dynamics.base import StepInfo, SwarmState
from encircle.dynamics.rigid_body import RigidBody, RigidBodyParams
from encircle.frames import GRAVITY
from encircle.kernels.attitude import finalize_kernel, finalize_kernel_parallel
from encircle.kernels.consensus import consensus_kernel, nominal_kernel, nominal_kernel_parallel
from encircle.kernels.glue import (
    gather3_kernel,
    gather3_kernel_parallel,
    rotate_kernel,
    rotate_kernel_parallel,
    slot_track_kernel,
    slot_track_kernel_parallel,
)
from encircle.kernels.hooke import (
    form_code,
    hooke_edges_kernel,
    hooke_list_kernel,
    hooke_list_kernel_parallel,
    hooke_swarm_kernel,
    moved_more_than,
    nearest_counts_kernel,
    nearest_counts_kernel_parallel,
    nearest_of_kernel,
    nearest_within_kernel,
    pairs_within_kernel,
    pairs_within_kernel_parallel,
    sort_pairs_kernel,
)
from encircle.kernels.nearest import (
    nearest_counts_lists_kernel,
    nearest_counts_lists_kernel_parallel,
    neighbour_lists_kernel,
    neighbour_lists_kernel_parallel,
)
from encircle.kernels.rigid_body import rigid_body_kernel, rigid_body_kernel_parallel

#: swarms of at least this many agents use the ``parallel=True`` kernels (``prange`` over agent blocks,
#: agents and cells) when numba has more than one thread (``NUMBA_NUM_THREADS``, default: the CPUs);
#: smaller ones the single-thread kernels, whose thread start-up would cost more than it saves. Measured
#: on the 2-core machine (docs/performance.md, "Both cores"). ``ENCIRCLE_PARALLEL_MIN_N`` overrides it
#: (0: always parallel; a huge value: never).
PARALLEL_MIN_N = int(os.environ.get("ENCIRCLE_PARALLEL_MIN_N", "4000"))


#: the simulator's glue kernels (:mod:`encircle.kernels.glue`: gathers and a few products per agent, memory
#: bound, tens of microseconds at 10,000 agents) run their parallel twins from this many agents only: below,
#: a parallel region's fork and join cost about what the second thread saves
GLUE_PARALLEL_MIN_N = 50_000


def use_parallel(n: int) -> bool:
    """Whether a kernel over ``n`` agents runs its parallel variant (:data:`PARALLEL_MIN_N`, numba's threads)."""
    return n >= PARALLEL_MIN_N and numba.get_num_threads() > 1


_Z3 = np.zeros((1, 3))


def _f64(a) -> np.ndarray:
    if type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous:
        return a  # the common case, without numpy's call overhead
    return np.ascontiguousarray(a, dtype=np.float64)


def _vec(x, n: int) -> np.ndarray:
    """``x`` (scalar or (n,)) as a contiguous float64 (n,) array, without a copy when it already is one."""
    a = np.asarray(x, dtype=np.float64)
    if a.shape == (n,) and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(np.broadcast_to(a, (n,)))


_Tables4 = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # pos, vel, rho_p, rho_v (a fixed length for *args)


def _nb_tables(edges: ConsensusEdges) -> _Tables4:
    """The received neighbour states (pos, vel, rho_p, rho_v) as contiguous float64 (E, 3) arrays."""
    pos, vel, rho_p, rho_v = (_f64(x).reshape(-1, 3) for x in (edges.nb_pos, edges.nb_vel, edges.nb_rho_p, edges.nb_rho_v))
    return pos, vel, rho_p, rho_v


def _hp(prm: HookeParams) -> tuple[float, float, float, float, int, float]:
    return float(prm.Rc), float(prm.Rs), float(prm.alpha), float(prm.beta), form_code(prm.form), float(prm.min_gap)


# ------------------------------------------------------------------------------------- avoidance
def fast_hooke_swarm(pos, vel, prm: HookeParams, return_counts: bool = False):
    """:func:`encircle.control.avoidance.hooke_swarm` (candidate pairs found by the spatial hash).
    ``return_counts``: ``(out, n_coincident, n_unresolved)`` as there."""
    out, _, nc, nu = hooke_swarm_kernel(_f64(pos), _f64(vel), *_hp(prm))
    return (out, nc, nu) if return_counts else out


def fast_pairs_within(pos, radius: float, sort: bool = True) -> np.ndarray:
    """:func:`encircle.control.avoidance.pairs_within` (rows sorted lexicographically; ``sort=False``: in
    the hash's order, for callers to whom the order does not matter — the sort costs as much as the search)."""
    pos = _f64(pos)
    if use_parallel(len(pos)):
        p = pairs_within_kernel_parallel(pos, float(radius), 0, numba.get_num_threads())
    else:
        p = pairs_within_kernel(pos, float(radius))
    if sort and len(p):
        p = sort_pairs_kernel(p, len(pos))  # = p[np.lexsort((p[:, 1], p[:, 0]))], in O(P + N)
    return p.astype(np.intp, copy=False)


def fast_nearest_within(pos, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Nearest other agent within ``radius`` per agent: (distance (N,) or inf, index (N,) or -1)."""
    return nearest_within_kernel(_f64(pos), float(radius))


def fast_nearest_counts(pos, radius: float, ra: float, rb: float) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Per agent the nearest other agent within ``radius`` (distance or inf, index or −1; ties: the lowest
    index) and the numbers of pairs within ``ra`` and ``rb`` (≤ ``radius``), in one pass of the hash."""
    pos = _f64(pos)
    k = nearest_counts_kernel_parallel if use_parallel(len(pos)) else nearest_counts_kernel
    nn, idx, na, nb = k(pos, float(radius), float(ra), float(rb))
    return nn, idx, int(na), int(nb)


def fast_nearest_of(pos, radius: float, agents) -> tuple[np.ndarray, np.ndarray]:
    """The nearest other agent within ``radius`` of each of ``agents`` (distance or inf, index or −1)."""
    return nearest_of_kernel(_f64(pos), float(radius), np.ascontiguousarray(agents, dtype=np.int64))


_NO_IDS = np.zeros(1, dtype=np.int64)


def fast_hooke_pair_accel(
    recv,
    own_pos,
    own_vel,
    nb_pos,
    nb_vel,
    prm: HookeParams,
    n_receivers: int,
    own_ids=None,
    nb_ids=None,
    return_counts: bool = False,
):
    """:func:`encircle.control.avoidance.hooke_pair_accel` (same optional indices and counts)."""
    recv = np.ascontiguousarray(recv, dtype=np.int64)
    if recv.size == 0:
        out = np.zeros((n_receivers, 3))
        return (out, 0, 0) if return_counts else out
    use_ids = own_ids is not None and nb_ids is not None
    oi = np.ascontiguousarray(own_ids, dtype=np.int64) if use_ids else _NO_IDS
    ni = np.ascontiguousarray(nb_ids, dtype=np.int64) if use_ids else _NO_IDS
    out, nc, nu = hooke_edges_kernel(
        recv, _f64(own_pos), _f64(own_vel), _f64(nb_pos), _f64(nb_vel), *_hp(prm), int(n_receivers), oi, ni, use_ids
    )
    return (out, nc, nu) if return_counts else out


VERLET_SKIN_M = 0.5  # m, default skin of the pair lists (rebuild once some agent has moved skin/2)


class VerletPairs:
    """Verlet neighbour list (the molecular-dynamics technique): the pairs within ``candidate_radius(radius)
    + skin`` at the last rebuild, reused while no agent has moved more than ``skin / 2`` since, which
    guarantees that every pair now within ``radius`` is in the list (two agents closed in by at most
    ``skin``; the candidate margin covers the rounding of the searches, also with ``skin = 0``). Exact:
    the caller still tests each listed pair against ``radius``. Rebuilt (spatial hash,
    :func:`pairs_within_kernel`) on the first call, when N changes, or when the check fails; a 20 Hz
    swarm at 1.2 m/s moves 6 cm per period, so a 0.5 m skin rebuilds at most every 4 periods."""

    def __init__(self, radius: float, skin: float = VERLET_SKIN_M):
        if radius <= 0 or skin < 0:
            raise ValueError("VerletPairs: radius must be > 0 and skin >= 0")
        self.radius, self.skin = float(radius), float(skin)
        self._ref: np.ndarray | None = None
        self._pairs = np.empty((0, 2), dtype=np.int64)
        self.rebuilds = 0

    def pairs(self, pos: np.ndarray) -> np.ndarray:
        pos = _f64(pos)
        if self._ref is None or self._ref.shape != pos.shape or moved_more_than(pos, self._ref, 0.5 * self.skin):
            r = candidate_radius(self.radius) + self.skin
            if use_parallel(len(pos)):  # room for a quarter more pairs than last time
                self._pairs = pairs_within_kernel_parallel(pos, r, (5 * len(self._pairs)) // 4, numba.get_num_threads())
            else:
                self._pairs = pairs_within_kernel(pos, r)
            self._ref = pos.copy()
            self.rebuilds += 1
        return self._pairs


NEAREST_SKIN_M = 1.0  # m, skin of the distance check's neighbour lists (true states at ≤ 3 m/s: a rebuild every ≥ 3 periods)


class NearestLists:
    """:func:`fast_nearest_counts` over Verlet neighbour lists (:mod:`encircle.kernels.nearest`): per agent
    the others within ``radius + skin`` (and a margin for rounding) at the last rebuild, rebuilt when some
    agent has moved more than ``skin / 2`` since (or N changed); then every agent now within ``radius`` of
    another is in that one's list, so the nearest neighbours and pair counts are those of the hash search,
    number for number, at a fraction of its cost per period."""

    def __init__(self, radius: float, skin: float = NEAREST_SKIN_M):
        if radius <= 0 or skin < 0:
            raise ValueError("NearestLists: radius must be > 0 and skin >= 0")
        self.radius, self.skin = float(radius), float(skin)
        self._ref: np.ndarray | None = None
        self._first = self._nbr = np.zeros(1, dtype=np.int64)
        self.rebuilds = 0

    def __call__(self, pos, ra: float, rb: float) -> tuple[np.ndarray, np.ndarray, int, int]:
        pos = _f64(pos)
        par = use_parallel(len(pos))
        if self._ref is None or self._ref.shape != pos.shape or moved_more_than(pos, self._ref, 0.5 * self.skin):
            r = (self.radius + self.skin) * (1.0 + 1e-9) + 1e-9  # the margin: rounding of the distances
            self._first, self._nbr = (neighbour_lists_kernel_parallel if par else neighbour_lists_kernel)(pos, r)
            self._ref = pos.copy()
            self.rebuilds += 1
        k = nearest_counts_lists_kernel_parallel if par else nearest_counts_lists_kernel
        nn, idx, na, nb = k(pos, self._first, self._nbr, self.radius, float(ra), float(rb))
        return nn, idx, int(na), int(nb)


def fast_hooke_list(pos, vel, prm: HookeParams, pairs: np.ndarray, return_counts: bool = False):
    """Σ_j u_ij (Eq. 5) over a candidate pair list (e.g. :class:`VerletPairs`); same numbers as
    :func:`fast_hooke_swarm` to rounding. ``return_counts`` as there."""
    pos, pairs = _f64(pos), np.ascontiguousarray(pairs, dtype=np.int64)
    if use_parallel(len(pos)):
        out, _, nc, nu = hooke_list_kernel_parallel(pos, _f64(vel), pairs, *_hp(prm), numba.get_num_threads())
    else:
        out, _, nc, nu = hooke_list_kernel(pos, _f64(vel), pairs, *_hp(prm))
    return (out, nc, nu) if return_counts else out


class FastHookeFilter(HookeFilter):
    """:class:`encircle.control.filters.HookeFilter` with the numba kernels (same numbers to rounding,
    same name). The swarm form keeps a :class:`VerletPairs` list between calls."""

    name = "hooke"

    def __init__(self, params: HookeParams, gamma2: float = 1.0, skin: float = VERLET_SKIN_M):
        super().__init__(params, gamma2)
        self.pair_list = VerletPairs(params.Rc, skin)

    def swarm(self, u_nom, pos, vel):
        a, nc, nu = fast_hooke_list(pos, vel, self.params, self.pair_list.pairs(pos), return_counts=True)
        self._count(nc, nu)
        return u_nom + self.gamma2 * a

    def edges(self, u_nom, own_pos, own_vel, recv, nb_pos, nb_vel, own_ids=None, nb_ids=None):
        a, nc, nu = fast_hooke_pair_accel(
            recv, own_pos, own_vel, nb_pos, nb_vel, self.params, len(own_pos), own_ids, nb_ids, return_counts=True
        )
        self._count(nc, nu)
        return u_nom + self.gamma2 * a


# ------------------------------------------------------------------------------------- consensus
def fast_consensus_accel(
    *, own: OwnState, formation: FormationRef, gains: Gains, target: TargetRef, edges: ConsensusEdges, feedforward: bool = False
) -> np.ndarray:
    """:func:`encircle.control.consensus.consensus_accel`."""
    recv = np.ascontiguousarray(edges.recv, dtype=np.int64)
    src = np.arange(len(recv), dtype=np.int64)
    nb = _nb_tables(edges)
    return consensus_kernel(
        _f64(own.pos),
        _f64(own.vel),
        _f64(formation.p),
        _f64(formation.v),
        _f64(formation.a),
        _f64(gains.kp),
        _f64(gains.kv),
        _f64(gains.pin),
        _f64(target.p),
        _f64(target.v),
        recv,
        src,
        _f64(edges.w),
        *nb,
        _f64(target.a) if feedforward else _Z3,
        bool(feedforward),
    )


def fast_nominal_command(
    cfg: LawConfig,
    *,
    own: OwnState,
    formation: FormationRef,
    target: TargetRef,
    gains: Gains,
    edges: ConsensusEdges | SharedEdges,
    hold: HoldRef,
) -> np.ndarray:
    """:func:`encircle.control.law.nominal_command`. With :class:`SharedEdges` the neighbour states are
    read from the agents' own arrays inside the kernel (no gathers)."""
    use_a = bool(cfg.accel_feedforward)
    pos, vel, rho_p, rho_v = _f64(own.pos), _f64(own.vel), _f64(formation.p), _f64(formation.v)
    recv = np.ascontiguousarray(edges.recv, dtype=np.int64)
    tables: _Tables4
    if isinstance(edges, SharedEdges):
        src = np.ascontiguousarray(edges.src, dtype=np.int64)
        tables = (pos, vel, rho_p, rho_v)
    else:
        src = np.arange(len(recv), dtype=np.int64)
        tables = _nb_tables(edges)
    use_hv = hold.vel is not None
    kernel = nominal_kernel_parallel if use_parallel(len(pos)) else nominal_kernel
    return kernel(
        float(cfg.gamma1),
        float(cfg.alt_kp),
        float(cfg.alt_kv),
        float(cfg.hold_kp),
        float(cfg.hold_kv),
        pos,
        vel,
        _f64(hold.z_ref),
        np.ascontiguousarray(hold.tracking, dtype=np.bool_),
        _f64(gains.kp),
        _f64(gains.kv),
        _f64(gains.pin),
        rho_p,
        rho_v,
        _f64(formation.a),
        _f64(target.p),
        _f64(target.v),
        _f64(target.a) if use_a else _Z3,
        use_a,
        recv,
        src,
        _f64(edges.w),
        *tables,
        _f64(hold.pos),
        _f64(hold.vel) if use_hv else _Z3,
        use_hv,
    )


def fast_finalize(
    cfg: LawConfig, U, vel, yaw, v_cap: float | None, horizon: float = 0.4, min_thrust_frac: float = 0.1
) -> tuple[AttitudeSetpoint, np.ndarray]:
    """:func:`encircle.control.law.finalize` (defaults of ``speed_capped_accel`` / ``accel_to_attitude``)."""
    U = _f64(U)
    yaw = _vec(yaw, U.shape[0])
    kernel = finalize_kernel_parallel if use_parallel(U.shape[0]) else finalize_kernel
    roll, pitch, yaw_o, thrust, accel, flags, capped = kernel(
        U,
        _f64(vel),
        yaw,
        float(cfg.a_max),
        float(cfg.period),
        0.0 if v_cap is None else float(v_cap),
        v_cap is not None,
        float(horizon),
        float(cfg.mass),
        float(cfg.max_tilt),
        0.0 if cfg.max_thrust is None else float(cfg.max_thrust),
        cfg.max_thrust is not None,
        float(min_thrust_frac),
        float(GRAVITY),
    )
    return AttitudeSetpoint(roll=roll, pitch=pitch, yaw=yaw_o, thrust=thrust, accel=accel, limited=flags), capped


# ------------------------------------------------------------------------------------- vehicle
class FastRigidBody(RigidBody):
    """:class:`encircle.dynamics.rigid_body.RigidBody` with the numba kernel (same state, clocks, numbers)."""

    name = "rigid_body"

    def __init__(self, params: RigidBodyParams = RigidBodyParams()):
        super().__init__(params)
        self._J = _f64(self.J)

    def step(self, state: SwarmState, sp: AttitudeSetpoint, T: float) -> tuple[SwarmState, StepInfo]:
        hs, ticks, N = self._prepare(state, T)
        # self._thrust, _torque, _last_att: the model's own float64 arrays (made by _prepare), updated in place
        par = use_parallel(N)
        kernel = rigid_body_kernel_parallel if par else rigid_body_kernel
        threads = (numba.get_num_threads(),) if par else ()
        P, V, E, W, max_step = kernel(
            _f64(state.pos),
            _f64(state.vel),
            _f64(state.euler),
            _f64(state.omega),
            self._thrust,
            self._torque,
            self._last_att,
            _vec(sp.roll, N),
            _vec(sp.pitch, N),
            _vec(sp.yaw, N),
            _vec(sp.thrust, N),
            hs,
            ticks,
            self.mass,
            self._J,
            GRAVITY,
            self.p.motor_tau,
            self.p.att_omega,
            self.p.att_zeta,
            self.p.max_rate,
            *threads,
        )
        return SwarmState(P, V, E, W), StepInfo(max_attitude_step=max_step)


# ------------------------------------------------------------------------------------- simulator glue
def _glue_parallel(n: int) -> bool:
    return n >= max(PARALLEL_MIN_N, GLUE_PARALLEL_MIN_N) and numba.get_num_threads() > 1


def fast_gather3(p, v, a, idx) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(p[idx], v[idx], a[idx])`` of three ``(M, 3)`` arrays (:mod:`encircle.kernels.glue`)."""
    idx = np.ascontiguousarray(idx, dtype=np.int64)
    k = gather3_kernel_parallel if _glue_parallel(len(idx)) else gather3_kernel
    return k(_f64(p), _f64(v), _f64(a), idx)


def fast_rotate(o, group, c, s, w) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The formation offsets of slots ``o (S, 2)`` turned per group (:func:`encircle.kernels.glue.rotate_kernel`)."""
    o = _f64(o)
    k = rotate_kernel_parallel if _glue_parallel(len(o)) else rotate_kernel
    return k(o, np.ascontiguousarray(group, dtype=np.int64), _f64(c), _f64(s), _f64(w))


def fast_slot_track(pos, tp, idx, rho, hunter) -> tuple[np.ndarray, np.ndarray]:
    """The logged slots and tracking errors (:func:`encircle.kernels.glue.slot_track_kernel`)."""
    pos = _f64(pos)
    k = slot_track_kernel_parallel if _glue_parallel(len(pos)) else slot_track_kernel
    return k(pos, _f64(tp), np.ascontiguousarray(idx, dtype=np.int64), _f64(rho), np.ascontiguousarray(hunter, dtype=np.bool_))


# ------------------------------------------------------------------------------------- warm-up
def warmup(parallel: bool = False) -> float:
    """Compile (or load from the on-disk cache) every kernel on a tiny input; returns the seconds taken.
    ``parallel``: the ``parallel=True`` variants too (what swarms of :data:`PARALLEL_MIN_N` agents and more run)."""
    global PARALLEL_MIN_N, GLUE_PARALLEL_MIN_N
    t0 = time.perf_counter()
    old = PARALLEL_MIN_N, GLUE_PARALLEL_MIN_N
    try:
        PARALLEL_MIN_N = GLUE_PARALLEL_MIN_N = 1 << 62  # the single-thread kernels
        _warm_once()
        if parallel and numba.get_num_threads() > 1:
            PARALLEL_MIN_N = GLUE_PARALLEL_MIN_N = 0
            _warm_once()
    finally:
        PARALLEL_MIN_N, GLUE_PARALLEL_MIN_N = old
    return time.perf_counter() - t0


def _warm_once() -> None:
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 3, (6, 3))
    vel = rng.normal(0, 1, (6, 3))
    for form in ("paper", "continuous"):
        prm = HookeParams(form=form)
        fast_hooke_swarm(pos, vel, prm)
        fast_hooke_pair_accel(np.array([0, 1]), pos, vel, pos[:2], vel[:2], prm, 6)
    fast_pairs_within(pos, 2.2)
    fast_nearest_within(pos, 2.2)
    fast_nearest_counts(pos, 2.2, 1.3, 0.4)
    fast_nearest_of(pos, 2.2, np.array([0, 3]))
    NearestLists(2.2)(pos, 1.3, 0.4)
    FastHookeFilter(HookeParams(), 1.0).swarm(np.zeros((6, 3)), pos, vel)  # Verlet list kernels
    cfg = LawConfig(
        gamma1=1.0,
        alt_kp=-2.0,
        alt_kv=-2.5,
        accel_feedforward=False,
        a_max=6.0,
        period=0.05,
        mass=1.5,
        max_tilt=np.deg2rad(35.0),
        max_thrust=29.4,
    )
    z = np.zeros((6, 3))
    o = np.ones(6)
    e = ConsensusEdges(np.array([0, 1]), np.ones(2), pos[:2], vel[:2], z[:2], z[:2])
    own, ref, gains = OwnState(pos, vel), FormationRef(z, z, z), Gains(-o, -o, o)
    hold = HoldRef(np.ones(6, bool), pos, pos[:, 2])
    for edges in (e, SharedEdges(np.array([0, 1]), np.array([1, 0]), np.ones(2))):
        u = fast_nominal_command(cfg, own=own, formation=ref, target=TargetRef(z, z, z), gains=gains, edges=edges, hold=hold)
    fast_consensus_accel(own=own, formation=ref, gains=gains, target=TargetRef(z, z, z), edges=e)
    sp, _ = fast_finalize(cfg, u, vel, np.zeros(6), 1.2)
    fast_finalize(cfg, u, vel, np.zeros(6), None)
    FastRigidBody().step(SwarmState.at_rest(pos), sp, 0.05)
    idx = np.array([0, 1, 1, 0, 2, 2])
    fast_gather3(pos[:3], vel[:3], z[:3], idx)
    fast_rotate(pos[:, :2], idx, o[:3], o[:3], o[:3])
    fast_slot_track(pos, pos[:3], idx, z, np.ones(6, bool))
    # the safety layer (control/safety): its per-agent projection, its row kernel and the priority allocation
    from encircle.control.safety.allocation import priority_accel
    from encircle.control.safety.barrier import BarrierParams, BrakingBarrier
    from encircle.kernels.barrier import barrier_rows_kernel

    close = pos * 0.2  # every pair within the barrier's range: rows are built and projected
    for rows_kernel in (None, barrier_rows_kernel):
        bb = BrakingBarrier(BarrierParams(Rs=1.5, a_brake=3.0, lag=0.1, period=0.05, a_max=6.0), rows_kernel=rows_kernel)
        bb.swarm(np.zeros((6, 3)), close, vel)
    for v_cap in (None, 1.0):
        priority_accel(vel, -vel, vel, 6.0, 0.05, v_cap, cap_the_sum=v_cap is not None)
    # the synthetic camera's compiled ground and camera effects (a reconnaissance agent's frames): a tiny
    # frame in float32 (grass only) and one in float64 (a road covers pixels), with camera noise drawn
    # with and without the blur (the effects' two noise kernels)
    from encircle.perception.camera import CameraIntrinsics
    from encircle.perception.render import SyntheticCamera
    from encircle.perception.render.scene import Road, VehicleTarget, WorldLayout

    cam = SyntheticCamera(CameraIntrinsics.from_fov(64, 48, 70.0), seed=0)
    car = [VehicleTarget((10.0, 0.0, 0.0))]
    for layout in (WorldLayout(), WorldLayout(roads=[Road(np.array([10.0, 0.0]), 0.0, 7.0)])):
        for seed in range(6):
            cam.render((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), car, layout=layout, noise_seed=seed)
