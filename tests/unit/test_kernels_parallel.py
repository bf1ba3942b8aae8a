"""The ``parallel=True`` kernels (issue 16, both cores) give the single-thread kernels' numbers — bit for bit
where each agent's sum keeps its order (rigid body, finalize, consensus, pair search, distance check), to
rounding for the pair force (per-thread buffers) — and a whole run is the same with and without them.
Speed is shown by ``encircle bench`` (docs/performance.md), not here."""

from __future__ import annotations

import os
import subprocess
import sys

import numba
import numpy as np
import pytest
from scipy.spatial import cKDTree

import encircle.kernels.fast as KF
from encircle.control.avoidance import HookeParams
from encircle.experiments import bench as B
from encircle.kernels import attitude, consensus, hooke, rigid_body

THREADS = min(2, numba.config.NUMBA_NUM_THREADS)


@pytest.fixture
def two_threads():
    old = numba.get_num_threads()
    numba.set_num_threads(THREADS)
    yield THREADS
    numba.set_num_threads(old)


@pytest.fixture
def swarm():
    sw = B.bench_swarm(1500, seed=2, spacing=2.0, close_frac=0.2)
    sw.hunter[::7] = False  # some agents hold instead of tracking
    return sw


def test_rigid_body_parallel_is_bitwise_the_single_thread_kernel(two_threads, swarm):
    body = KF.FastRigidBody()
    st = swarm.state.copy()
    st.omega[:] = np.random.default_rng(1).normal(0, 2.0, st.omega.shape)  # some large increments: the exact fallback
    sp = B.NumbaPath(swarm, HookeParams()).law(st.pos, st.vel)
    hs, ticks, N = body._prepare(st, 0.05)
    args = [st.pos, st.vel, st.euler, st.omega]
    const = (hs, ticks, body.mass, body._J, 9.80665, body.p.motor_tau, body.p.att_omega, body.p.att_zeta, body.p.max_rate)
    sp_args = [np.ascontiguousarray(np.broadcast_to(x, (N,)), dtype=float) for x in (sp.roll, sp.pitch, sp.yaw, sp.thrust)]
    act1 = [body._thrust.copy(), body._torque.copy(), body._last_att.copy()]
    act2 = [a.copy() for a in act1]
    out1 = rigid_body.rigid_body_kernel(*args, *act1, *sp_args, *const)
    out2 = rigid_body.rigid_body_kernel_parallel(*args, *act2, *sp_args, *const, two_threads)
    for a, b in zip(out1, out2):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(act1, act2):
        np.testing.assert_array_equal(a, b)


def test_finalize_and_nominal_parallel_are_bitwise(two_threads, swarm):
    rng = np.random.default_rng(3)
    N = swarm.n
    U = rng.normal(0, 5, (N, 3))
    vel, yaw = swarm.state.vel, rng.uniform(-3, 3, N)
    args = (U, vel, yaw, 6.0, 0.05, 1.2, True, 0.4, 1.5, np.deg2rad(35), 29.4, True, 0.1, 9.80665)
    for a, b in zip(attitude.finalize_kernel(*args), attitude.finalize_kernel_parallel(*args)):
        np.testing.assert_array_equal(a, b)
    s = swarm
    perm = rng.permutation(len(s.recv))  # edges in no particular order, several per receiver
    recv, src, w = s.recv[perm].astype(np.int64), s.src[perm].astype(np.int64), rng.uniform(0.5, 2, len(perm))
    pos, v = s.state.pos, s.state.vel
    rho = rng.normal(0, 1, (N, 3))
    hv = rng.normal(0, 1, (N, 3))
    for use_a, use_hv in ((False, False), (True, True)):
        a = (1.0, -2.0, -2.5, -1.0, -1.5, pos, v, s.z_ref, s.hunter, s.kp, s.kv, s.pin, rho, rho * 0.1, rho * 0.01)
        b = (s.chi_p, s.chi_v, rho * 0.2, use_a, recv, src, w, pos, v, rho, rho * 0.1, s.hold_pos, hv, use_hv)
        np.testing.assert_array_equal(consensus.nominal_kernel(*a, *b), consensus.nominal_kernel_parallel(*a, *b))


def test_pair_search_and_distance_check_parallel_are_bitwise(two_threads, swarm):
    pos = swarm.state.pos
    ref = hooke.pairs_within_kernel(pos, 2.7)
    for expect in (0, 10, 2 * len(ref)):  # 10 (with 4 per agent at 1,500 agents: room for 6,000): the same
        np.testing.assert_array_equal(ref, hooke.pairs_within_kernel_parallel(pos, 2.7, expect, 3))
    dense = hooke.pairs_within_kernel(pos, 9.0)  # ≈ 70 pairs per agent: the per-thread buffers overflow
    assert len(dense) > 4 * len(pos) + 2 * 64
    np.testing.assert_array_equal(dense, hooke.pairs_within_kernel_parallel(pos, 9.0))  # the two-pass fallback
    np.testing.assert_array_equal(dense, hooke.pairs_within_kernel_parallel(pos, 9.0, len(dense)))
    a = hooke.nearest_counts_kernel(pos, 4.0, 1.3, 0.4)
    b = hooke.nearest_counts_kernel_parallel(pos, 4.0, 1.3, 0.4)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert a[2] == len(hooke.pairs_within_kernel(pos, 1.3)) > 0  # the counts are the pair search's


def test_pair_force_parallel_equals_to_rounding(two_threads, swarm):
    pos, vel = swarm.state.pos, swarm.state.vel
    prm = KF._hp(HookeParams())
    pairs = hooke.pairs_within_kernel(pos, 2.7)
    assert len(pairs) > 512  # several chunks
    a = hooke.hooke_list_kernel(pos, vel, pairs, *prm)
    b = hooke.hooke_list_kernel_parallel(pos, vel, pairs, *prm, two_threads)
    np.testing.assert_allclose(b[0], a[0], rtol=0, atol=1e-12 * max(1.0, np.abs(a[0]).max()))
    assert a[1:] == b[1:] and a[1] > 0


def test_whole_run_same_with_the_parallel_kernels(two_threads, monkeypatch):
    """The runner with every kernel parallel (threshold 0) reproduces the single-thread run to 1e-9."""
    from encircle.config.scenario import load_scenario_dict
    from encircle.experiments.swarm_scenario import swarm_scenario
    from encircle.sim.runner import simulate

    scn = load_scenario_dict(swarm_scenario(120, 6, 2.0))
    monkeypatch.setattr(KF, "PARALLEL_MIN_N", 1 << 62)
    one = simulate(scn)
    monkeypatch.setattr(KF, "PARALLEL_MIN_N", 0)
    assert KF.use_parallel(120) is (two_threads > 1)
    par = simulate(scn)
    for k in ("pos", "vel", "euler", "cmd", "nn_dist"):
        np.testing.assert_allclose(getattr(par.log, k), getattr(one.log, k), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(par.log.limited, one.log.limited)
    assert par.collisions_rs == one.collisions_rs and par.min_distance_m == pytest.approx(one.min_distance_m, abs=1e-12)


def test_threshold_and_numba_num_threads_are_respected(two_threads, monkeypatch):
    monkeypatch.setattr(KF, "PARALLEL_MIN_N", 1000)
    assert not KF.use_parallel(999)
    assert KF.use_parallel(1000) is (two_threads > 1)
    numba.set_num_threads(1)
    assert not KF.use_parallel(10**6)  # one thread: the single-thread kernels
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "ENCIRCLE_PARALLEL_MIN_N": "10"}
    code = "import encircle.kernels.fast as k, numba; print(numba.get_num_threads(), k.PARALLEL_MIN_N, k.use_parallel(10**6))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout.split()
    assert out == ["1", "10", "False"]


def test_distance_check_two_passes_match_the_kd_tree():
    """Agents with a neighbour within NEAR_RADIUS_M, within NEAREST_RADIUS_M only, and with nobody within it."""
    from encircle.sim import distances as D

    rng = np.random.default_rng(8)
    n = D.LARGE_SWARM + 300
    pos = np.zeros((n, 3))
    pos[:, :2] = 7.0 * np.stack(np.divmod(np.arange(n), 50), axis=1) + rng.uniform(-0.5, 0.5, (n, 2))  # ~7 m apart
    pos[:300] = pos[300:600] + rng.normal(0, 1.0, (300, 3))  # close pairs, some within Rs and contact
    pos[-1] = [9000.0, 9000.0, 0.0]
    fast = D.nearest_and_close_pairs(pos, 1.3, 0.4)
    old = D.LARGE_SWARM
    try:
        D.LARGE_SWARM = 10**9
        ref = D.nearest_and_close_pairs(pos, 1.3, 0.4)
    finally:
        D.LARGE_SWARM = old
    np.testing.assert_array_equal(fast[0], ref[0])
    np.testing.assert_array_equal(np.linalg.norm(pos[fast[1]] - pos, axis=1), fast[0])
    assert fast[2] == ref[2] > 0 and fast[3] == ref[3] > 0
    assert np.sum(fast[0] > D.NEAR_RADIUS_M) > 100 and fast[0][-1] > D.NEAREST_RADIUS_M  # every pass had work


def test_pair_candidates_of_a_moving_large_swarm_are_the_k_d_trees_pairs(two_threads):
    """The per-pair minima's candidates (sim/distances.py ``PairCandidates``): for a large swarm a Verlet
    list kept over the records; once PairMinima keeps ``d <= radius`` they are, record after record, the
    k-d tree's pairs within the radius — also across the list's rebuilds."""
    from encircle.sim import distances as D

    rng = np.random.default_rng(11)
    n = D.LARGE_SWARM + 400
    pos = np.zeros((n, 3))
    pos[:, :2] = 3.1 * np.stack(np.divmod(np.arange(n), 60), axis=1) + rng.uniform(-0.8, 0.8, (n, 2))
    pos[:, 2] = 10 + rng.normal(0, 0.3, n)
    pos[:200] = pos[200:400] + rng.normal(0, 0.8, (200, 3))
    vel = rng.normal(0, 0.5, (n, 3))
    radius = 4.4  # 2 Rc of the default

    def kept(p, x):
        d = np.linalg.norm(x[p[:, 0]] - x[p[:, 1]], axis=1)
        keep = p[d <= radius]
        return keep[np.lexsort((keep[:, 1], keep[:, 0]))]

    cand = D.PairCandidates(radius)
    for _ in range(12):  # 0.05 s records at up to a few m/s: several rebuilds
        got = cand(pos)
        assert np.all(got[:, 0] < got[:, 1])
        tree = cKDTree(pos).query_pairs(radius, output_type="ndarray")
        assert len(tree) > n  # most agents have a neighbour or two within the radius
        np.testing.assert_array_equal(kept(got, pos), kept(tree, pos))
        pos = pos + 0.05 * vel
    assert 1 < cand._verlet.rebuilds < 12


def test_the_pair_sort_is_lexsort():
    """``fast_pairs_within``'s rows in lexicographic order by the O(P + N) sort: np.lexsort's rows."""
    rng = np.random.default_rng(5)
    for n, P in ((1, 0), (2, 1), (50, 300), (3000, 20000)):
        i = rng.integers(0, max(1, n - 1), P)
        j = i + 1 + rng.integers(0, n, P) % np.maximum(1, n - 1 - i)
        p = np.unique(np.stack([i, j], axis=1), axis=0)
        p = p[rng.permutation(len(p))]
        want = p[np.lexsort((p[:, 1], p[:, 0]))] if len(p) else p
        np.testing.assert_array_equal(hooke.sort_pairs_kernel(np.ascontiguousarray(p, np.int64).reshape(-1, 2), n), want)
    pos = rng.uniform(0, 30, (2500, 3))
    from encircle.control.avoidance import pairs_within

    ref = pairs_within(pos, 2.2)  # the k-d tree's pairs, in its order
    np.testing.assert_array_equal(KF.fast_pairs_within(pos, 2.2), ref[np.lexsort((ref[:, 1], ref[:, 0]))])


def test_output_kernels_are_the_numpy_expressions():
    """kernels/outputs.py: the Parquet grid and the per-pair minima update give numpy's numbers to the bit."""
    from encircle.kernels import outputs as O
    from encircle.sim.tables import ANGLE_STEP, LENGTH_STEP

    rng = np.random.default_rng(9)
    x = rng.normal(0, 300, (200_000, 3))[:, 1]  # strided, as the columns of a (rows, 3) block
    x[::97], x[5], x[6], x[7] = np.nan, 1e300, -np.inf, 0.5 * LENGTH_STEP  # a tie rounds to even
    for step in (LENGTH_STEP, ANGLE_STEP):
        with np.errstate(all="ignore"):
            want = (np.round(x / step) * step).astype(np.float32)
        np.testing.assert_array_equal(O.grid_f32(x, 1.0 / step, step), want)
    P = rng.normal(0, 20, (5000, 3))
    pairs = np.unique(np.sort(rng.integers(0, 5000, (40_000, 2)), axis=1), axis=0)
    pairs = pairs[pairs[:, 0] < pairs[:, 1]]
    at = rng.permutation(len(pairs))
    D0, T0 = rng.uniform(0, 40, len(pairs)), np.zeros(len(pairs))
    D0[::5] = np.inf
    D, T = D0.copy(), T0.copy()
    O.pair_minima_update(P, pairs, at, D, T, 25.0, 3.5)
    d = np.linalg.norm(P[pairs[:, 0]] - P[pairs[:, 1]], axis=1)
    closer = (d <= 25.0) & (d < D0[at])
    D0[at[closer]], T0[at[closer]] = d[closer], 3.5
    assert closer.sum() > 1000
    np.testing.assert_array_equal(D, D0)
    np.testing.assert_array_equal(T, T0)


def test_the_parallel_cell_hash_is_the_serial_one(two_threads):
    """``build_cell_hash_parallel`` (cells and keys over the threads, the counting sort serial): the same
    order, sorted cells and bucket starts, also with negative coordinates and agents sharing a cell."""
    rng = np.random.default_rng(5)
    pos = np.concatenate([rng.uniform(-200, 200, (20_000, 3)), np.zeros((50, 3)), rng.normal(0, 0.1, (50, 3))])
    for h in (0.7, 4.0, 37.0):
        for a, b in zip(hooke.build_cell_hash(pos, h), hooke.build_cell_hash_parallel(pos, h)):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("threads", [1, THREADS])
def test_the_distance_checks_neighbour_lists_give_the_hash_searchs_numbers(threads):
    """``NearestCheck`` (Verlet neighbour lists kept between periods) against ``nearest_and_close_pairs``
    (the hash every period) on a swarm that moves, some agents fast (rebuilds) and some coincident (ties:
    the lowest index) or far from everyone (the second search): every period the same distances, indices
    and counts."""
    from encircle.sim.distances import NearestCheck, nearest_and_close_pairs

    old = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        rng = np.random.default_rng(8)
        n = 5000
        pos = rng.uniform(0, 60, (n, 3))
        pos[:, 2] *= 0.1
        pos[10] = pos[11] = pos[12]  # ties
        pos[-3:] += 500.0  # far from the swarm, two of them close together
        pos[-1] = pos[-2] + [0.3, 0.0, 0.0]
        vel = rng.normal(0, 0.5, (n, 3))
        vel[::50] *= 3.0
        check = NearestCheck(1.0, 0.4)
        for _ in range(25):
            a, b = check(pos), nearest_and_close_pairs(pos, 1.0, 0.4)
            np.testing.assert_array_equal(a[0], b[0])
            np.testing.assert_array_equal(a[1], b[1])
            assert a[2:] == b[2:]
            pos = pos + 0.05 * vel
        assert 1 < check._lists.rebuilds < 25 and a[2] > 0
    finally:
        numba.set_num_threads(old)
