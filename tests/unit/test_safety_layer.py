"""The priority allocation and the braking-barrier safety layer (docs/design.md §3.2–3.3)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from encircle.control.limits import clip_norm, speed_capped_accel
from encircle.control.safety.allocation import budget_scale, priority_accel
from encircle.control.safety.barrier import (
    BarrierParams,
    BrakingBarrier,
    backup_command,
    barrier_range,
    barrier_rows,
    make_braking_barrier,
)
from encircle.control.safety.project import safe_commands

PRM = BarrierParams(Rs=1.3, a_brake=3.0, lag=0.17, period=0.05, a_max=6.0)
vec = arrays(np.float64, (6, 3), elements=st.floats(-20, 20))


@settings(deadline=None)
@given(vec, vec)
def test_budget_scale_is_the_largest_that_fits(a, t):
    a, _ = clip_norm(a, 6.0)
    s = budget_scale(a, t, 6.0)
    assert np.all((s >= 0) & (s <= 1))
    assert np.all(np.linalg.norm(a + s[:, None] * t, axis=1) <= 6.0 * (1 + 1e-9))
    grow = (s < 1) & (np.linalg.norm(t, axis=1) > 1e-6)
    assert np.all(np.linalg.norm(a[grow] + (s[grow] + 1e-6)[:, None] * t[grow], axis=1) > 6.0 - 1e-9)


@settings(deadline=None)
@given(vec, vec, arrays(np.float64, (6, 3), elements=st.floats(-4, 4)))
def test_priority_keeps_the_avoidance_part_and_the_paper_where_nobody_pushes(t, a, vel):
    a[:2] = 0.0  # two agents without a push
    U, lim = priority_accel(t, a, vel, 6.0, 0.05, 1.2)
    ac, _ = clip_norm(a, 6.0)
    paper, _ = speed_capped_accel(clip_norm(t, 6.0)[0], vel, 0.05, 1.2)
    np.testing.assert_array_equal(U[:2], paper[:2])
    pushed = np.any(a != 0, axis=1)
    if not pushed.any():
        return
    # the avoidance part is flown whole: U − a_av is a non-negative multiple of the capped tracking part
    rest = U[pushed] - ac[pushed]
    cross = np.cross(rest, paper[pushed])
    assert np.allclose(cross, 0.0, atol=1e-6 * (1 + np.abs(paper[pushed]).max()) * (1 + np.abs(rest).max()))
    assert np.all(np.einsum("ij,ij->i", rest, paper[pushed]) >= -1e-9)
    assert np.all(np.linalg.norm(U[pushed], axis=1) <= 6.0 * (1 + 1e-9))


@pytest.mark.parametrize("cap", [None, 1.2, 3.0])
@pytest.mark.parametrize("cap_the_sum", [False, True])
def test_compiled_priority_allocation_equals_numpy(cap, cap_the_sum):
    """The compiled allocation (one pass per agent) gives the numpy reference's commands and limit flags."""
    from encircle.control.safety.allocation import HAVE_NUMBA, priority_accel_np

    if not HAVE_NUMBA:
        pytest.skip("numba not installed: priority_accel is the numpy reference")
    rng = np.random.default_rng(7)
    t, a, vel = rng.normal(0, 4, (500, 3)), rng.normal(0, 4, (500, 3)), rng.normal(0, 2, (500, 3))
    a[::3] = 0.0
    U, lim = priority_accel(t, a, vel, 6.0, 0.05, cap, cap_the_sum)
    U_ref, lim_ref = priority_accel_np(t, a, vel, 6.0, 0.05, cap, cap_the_sum)
    np.testing.assert_allclose(U, U_ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(lim, lim_ref)
    assert 0 < lim.sum() < len(lim)


def test_speed_cap_does_not_cancel_a_separating_push():
    # at the cap, moving east; a neighbour ahead pushes west-east? here: pushes further east (away from one behind)
    vel = np.array([[1.2, 0.0, 0.0]])
    track = np.zeros((1, 3))
    push = np.array([[3.0, 0.0, 0.0]])
    U, _ = priority_accel(track, push, vel, 6.0, 0.05, 1.2)
    assert U[0, 0] == pytest.approx(3.0)
    old, _ = speed_capped_accel(track + push, vel, 0.05, 1.2)  # the paper's order: the cap removes the push
    assert old[0, 0] == pytest.approx(0.0)


def _rand_states(rng, n, spacing, speed):
    """n agents on a jittered square grid (no two closer than ``spacing − 0.6`` m), random velocities and commands."""
    side = int(np.ceil(np.sqrt(n)))
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n] * spacing
    pos = np.column_stack([g + rng.uniform(-0.3, 0.3, (n, 2)), rng.uniform(-5.2, -4.8, n)])
    vel = rng.normal(0, speed, (n, 3))
    vel[:, 2] *= 0.1
    return pos, vel, rng.normal(0, 3, (n, 3))


@pytest.mark.parametrize("seed", range(5))
def test_swarm_equals_edges_and_meets_every_row(seed):
    """Contract: with a perfect transport ``swarm`` and ``edges`` give the same commands; the commands meet
    every row of every pair within range; an agent whose nominal meets its rows keeps it exactly."""
    rng = np.random.default_rng(seed)
    pos, vel, u = _rand_states(rng, 40, 3.0, 0.8)  # dense enough for rows, not so dense that rows contradict
    bb = BrakingBarrier(PRM)
    us = bb.swarm(u, pos, vel)
    n = len(pos)
    recv = np.repeat(np.arange(n), n - 1)
    src = np.array([j for i in range(n) for j in range(n) if j != i])
    ue = BrakingBarrier(PRM).edges(u, pos, vel, recv, pos[src], vel[src])
    np.testing.assert_allclose(us, ue, atol=1e-7)
    # per agent alone (M = 1, as an agent process does)
    for i in range(0, n, 7):
        others = np.delete(np.arange(n), i)
        ui = BrakingBarrier(PRM).edges(
            u[i : i + 1], pos[i : i + 1], vel[i : i + 1], np.zeros(n - 1, np.intp), pos[others], vel[others]
        )
        np.testing.assert_allclose(ui[0], us[i], atol=1e-7)
    dp = pos[recv] - pos[src]
    nrm, b, _ = barrier_rows(dp, vel[recv] - vel[src], PRM)
    w = np.linalg.norm(vel[recv], axis=1) + np.linalg.norm(vel[src], axis=1) + 2 * PRM.a_max * PRM.period
    inr = np.linalg.norm(dp, axis=1) <= barrier_range(w, PRM)
    lhs = np.einsum("ij,ij->i", nrm, us[recv])
    assert bb.counters()["safety_infeasible"] == 0
    assert np.all(lhs[inr] >= b[inr] - 1e-6)
    meets = np.einsum("ij,ij->i", nrm, u[recv]) >= b - 1e-9 * (1 + np.abs(b))
    untouched = np.array([np.all(meets[(recv == i) & inr]) for i in range(n)])
    np.testing.assert_array_equal(us[untouched], u[untouched])
    assert bb.counters()["safety_interventions"] == int((~untouched).sum()) > 0


def test_rows_only_for_pairs_within_the_speed_range():
    """Sparse: a spread-out swarm at rest builds no row; the range grows with the speeds as (F1)."""
    g = np.stack(np.meshgrid(np.arange(20) * 2.6, np.arange(20) * 2.6), -1).reshape(-1, 2)
    pos = np.column_stack([g, np.full(len(g), -5.0)])
    bb = BrakingBarrier(PRM)
    u = np.zeros_like(pos)
    bb.swarm(u, pos, np.zeros_like(pos))
    # at rest the range is Rs + one period + the worst-case lag: 1.3 + 0.6·0.22 + 6·0.17² + (0.6 + 12·0.17)²/12 < 2.6
    assert bb.rows == 0
    assert barrier_range(6.0, PRM) == pytest.approx(1.3 + 6 * 0.22 + 6 * 0.17**2 + (6 + 12 * 0.17) ** 2 / 12)
    vel = np.zeros_like(pos)
    vel[:, 0] = 3.0
    vel[::2, 0] = -3.0
    bb.swarm(u, pos, vel)
    assert 0 < bb.rows < 0.2 * len(pos) * (len(pos) - 1)


def _two_agents(v, filt, lag_steps, steps=400, T=0.05):
    """Two point masses head-on, each commanding full speed towards the other (nominal), the command
    applied ``lag_steps`` periods late (then held for a period) and clipped to a_max."""
    p = np.array([[-6.0, 0.0, -5.0], [6.0, 0.0, -5.0]])
    vel = np.array([[v, 0, 0], [-v, 0, 0]], float)
    queue = [np.zeros((2, 3))] * lag_steps
    dmin = np.inf
    for _ in range(steps):
        u_nom = 2.0 * (np.array([[v, 0, 0], [-v, 0, 0]]) - vel)
        u, _ = clip_norm(filt(u_nom, p, vel), 6.0)
        queue.append(u)
        a = queue.pop(0)
        for _ in range(10):
            vel = vel + a * T / 10
            p = p + vel * T / 10
        dmin = min(dmin, float(np.linalg.norm(p[0] - p[1])))
    return dmin


@settings(deadline=None, max_examples=6)
@given(st.floats(0.5, 4.0), st.integers(0, 3))
def test_head_on_pair_stops_outside_rs_with_lag(v, lag_steps):
    """The barrier's lag is the delay plus the period the command is held: the pair stops at Rs, for
    delays up to 3 periods beyond the hold (the worst-case closing during the lag, docs/design.md §3.2)."""
    f = make_braking_barrier(Rs=1.3, a_brake=3.0, lag=(lag_steps + 1) * 0.05, period=0.05, a_max=6.0)
    assert _two_agents(v, f, lag_steps) >= 1.3 - 1e-3  # discrete time: within a millimetre
    assert _two_agents(v, lambda u, p, vel: u, lag_steps) < 1.3  # without it they collide


def test_projection_is_exact_and_compiled_equals_python():
    """project_agents against SLSQP on random row sets (feasible ones), and the compiled function
    against its plain-Python self (``py_func``) where numba is installed."""
    from scipy.optimize import minimize

    from encircle.control.safety.project import project_agents

    rng = np.random.default_rng(3)
    A, K = 30, 5
    N = rng.normal(size=(A * K, 3))
    N /= np.linalg.norm(N, axis=1)[:, None]
    B = rng.normal(-0.5, 1.0, A * K)
    off = np.arange(A + 1, dtype=np.int64) * K
    uh = rng.normal(0, 2, (A, 3))
    u, ok, changed = project_agents(uh, off, N, B, 1e-9)
    assert ok.sum() > A // 2 and changed.sum() > 3
    for a in np.flatnonzero(ok):
        n, b = N[off[a] : off[a + 1]], B[off[a] : off[a + 1]]
        assert np.all(n @ u[a] >= b - 1e-7)
        r = minimize(
            lambda x, a=a: ((x - uh[a]) ** 2).sum(),
            uh[a],
            constraints=[{"type": "ineq", "fun": lambda x, n=n, b=b: n @ x - b}],
            method="SLSQP",
            options={"ftol": 1e-12},
        )
        np.testing.assert_allclose(u[a], r.x, atol=1e-5)
    if hasattr(project_agents, "py_func"):
        u2, ok2, ch2 = project_agents.py_func(uh, off, N, B, 1e-9)
        np.testing.assert_allclose(u2, u, atol=1e-12)
        np.testing.assert_array_equal(ok2, ok)


def _full_thrust_pair(filt, lag_steps, d0=4.0, steps=200, T=0.05):
    """Two point masses at rest ``d0`` apart whose nominal is full thrust towards each other, the command
    applied ``lag_steps`` periods late (then held for a period) and clipped to a_max: during the lag the
    pair keeps closing at ``2 a_max`` whatever the barrier commands now."""
    p = np.array([[-d0 / 2, 0.0, -5.0], [d0 / 2, 0.0, -5.0]])
    vel = np.zeros((2, 3))
    queue = [np.zeros((2, 3))] * lag_steps
    dmin = np.inf
    for _ in range(steps):
        u, _ = clip_norm(filt(np.array([[6.0, 0, 0], [-6.0, 0, 0]]), p, vel), 6.0)
        queue.append(u)
        a = queue.pop(0)
        for _ in range(10):
            vel = vel + a * T / 10
            p = p + vel * T / 10
        dmin = min(dmin, float(np.linalg.norm(p[0] - p[1])))
    return dmin


@pytest.mark.parametrize("lag_steps", [0, 1, 2, 3])
def test_pair_accelerating_together_stops_outside_rs_with_lag(lag_steps):
    """The barrier's prediction over the lag takes the worst-case closing acceleration 2 a_max (the
    commands already in flight), not the current relative velocity alone (docs/design.md §3.2): the pair
    stays outside Rs at every lag; with ``lag_accel=0`` (the prediction at the current relative velocity)
    it gets inside Rs once the lag is 4 periods (0.2 s, the rigid body's is 0.17 s)."""
    lag = (lag_steps + 1) * 0.05
    f = make_braking_barrier(Rs=1.3, a_brake=3.0, lag=lag, period=0.05, a_max=6.0)
    assert _full_thrust_pair(f, lag_steps) >= 1.3
    if lag_steps == 3:
        f0 = make_braking_barrier(Rs=1.3, a_brake=3.0, lag=lag, period=0.05, a_max=6.0, lag_accel=0.0)
        assert _full_thrust_pair(f0, lag_steps) < 1.2


def test_barrier_command_stays_within_a_max():
    """Nothing after the layer re-clips its push (docs/design.md §3.2): a projection longer than a_max
    is brought back onto the sphere along the segment to the shortest command that meets the rows (so
    every row still holds); rows that no command within a_max meets get the shortest solution scaled to a_max."""
    n = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    b = np.array([4.0, 1.0, -9.0])
    ub = np.array([[0.0, -6.0, 0.0]])
    # the projection of (0, 6, 0) onto the first two rows is (4, 6, 1), |.| > 6; u0 = (4, 0, 1), then along y
    out, status = safe_commands(np.array([[0.0, 6.0, 0.0]]), np.array([0, 3]), n, b, ub, 6.0, 1e-9)
    assert np.linalg.norm(out[0]) == pytest.approx(6.0)
    assert np.all(n @ out[0] >= b - 1e-9)
    np.testing.assert_allclose(out[0], [4.0, np.sqrt(36 - 17), 1.0])
    assert status[0] == 0
    # x ≥ 7 and z ≥ 1: no command within 6 m/s² meets them; u0 = (7, 0, 1) scaled to 6
    out, status = safe_commands(np.zeros((1, 3)), np.array([0, 2]), n[:2], np.array([7.0, 1.0]), ub, 6.0, 1e-9)
    np.testing.assert_allclose(out[0], np.array([7.0, 0.0, 1.0]) * 6.0 / np.sqrt(50.0))
    assert status[0] == 2
    # x ≥ 1 and −x ≥ 1 contradict: capped at the backup (n · ub = 0 for both), x = 0
    out, status = safe_commands(np.array([[2.0, 1.0, 0.0]]), np.array([0, 2]), n[[0, 2]], np.array([1.0, 1.0]), ub, 6.0, 1e-9)
    np.testing.assert_allclose(out[0], [0.0, 1.0, 0.0], atol=1e-12)
    assert status[0] == 1


def _squeezed_rows(rng, A, K):
    """Row sets that mostly contradict each other: K rows with normals from every side and b > 0."""
    N = rng.normal(size=(A * K, 3))
    N /= np.linalg.norm(N, axis=1)[:, None]
    B = rng.uniform(-1.0, 4.0, A * K)
    return N, B, np.arange(A + 1, dtype=np.int64) * K


@pytest.mark.parametrize("seed", range(3))
def test_contradicting_rows_are_capped_at_the_backup(seed):
    """An agent squeezed from opposite sides (rows that no command meets) flies the projection onto its
    rows capped at the backup command, ``b ← min(b, n · u_b)``: always a command, within a_max, meeting every
    capped row; an agent with a solution within a_max gets exactly the projection (the same as
    :func:`project_agents`), never capped. Compiled equals plain Python."""
    from encircle.control.safety.project import project_agents

    rng = np.random.default_rng(seed)
    A, K = 200, 6
    N, B, off = _squeezed_rows(rng, A, K)
    uh = rng.normal(0, 3, (A, 3))
    vel = rng.normal(0, 2, (A, 3))
    vel[:5] = 0.0
    ub = backup_command(vel, PRM)
    u, status = safe_commands(uh, off, N, B, ub, PRM.a_max, PRM.tol)
    capped = status == 1
    assert 0 < capped.sum() < A
    assert np.all(np.linalg.norm(u, axis=1) <= PRM.a_max * (1 + 1e-6))
    proj, ok, _ = project_agents(uh, off, N, B, PRM.tol)
    for a in range(A):
        n, b = N[off[a] : off[a + 1]], B[off[a] : off[a + 1]]
        if capped[a]:
            bc = np.minimum(b, n @ ub[a])
            assert np.all(n @ u[a] >= bc - 1e-7)
            assert not ok[a]
            assert np.all(n @ ub[a] >= bc - 1e-9)
        elif status[a] == 0:
            assert ok[a] and np.all(n @ u[a] >= b - 1e-7)
            if np.linalg.norm(proj[a]) <= PRM.a_max:
                np.testing.assert_allclose(u[a], proj[a], atol=1e-12)
        else:  # no solution within a_max: the shortest one, scaled
            assert ok[a] and np.linalg.norm(u[a]) == pytest.approx(PRM.a_max)
    if hasattr(safe_commands, "py_func"):
        u2, s2 = safe_commands.py_func(uh, off, N, B, ub, PRM.a_max, PRM.tol)
        np.testing.assert_allclose(u2, u, atol=1e-12)
        np.testing.assert_array_equal(s2, status)


def test_backup_command_brakes_along_the_velocity():
    """The backup decelerates at a_bk (the whole braking, 6 m/s² here) along the own velocity; slower than
    a_bk T it stops within the period."""
    vel = np.array([[3.0, 0.0, 0.0], [0.0, -0.1, 0.0], [0.0, 0.0, 0.0]])
    ub = backup_command(vel, PRM)
    np.testing.assert_allclose(ub, [[-6.0, 0.0, 0.0], [0.0, 0.1 / 0.05, 0.0], [0.0, 0.0, 0.0]])


class _Capture(BrakingBarrier):
    """Records the row stage's output (the agents to project and their rows) instead of projecting."""

    def _project_active(self, u, active, offsets, n, b, ub):
        self.got = (np.asarray(active), np.asarray(offsets), np.asarray(n), np.asarray(b))
        return super()._project_active(u, active, offsets, n, b, ub)


def _rows_by_agent(got):
    active, offsets, n, b = got
    out = {}
    for q, a in enumerate(active):
        rows = np.column_stack([n[offsets[q] : offsets[q + 1]], b[offsets[q] : offsets[q + 1]]])
        out[int(a)] = rows[np.lexsort(rows.T[::-1])]
    return out


@pytest.mark.parametrize("seed", range(6))
def test_numba_rows_kernel_builds_the_numpy_rows(seed):
    """The numba row stage (pair search, rows and their test in one pass, ``kernels/barrier.py``) finds
    the same agents to project with the same rows (to 1e-9) as the numpy path, and the same counters, on
    random dense states: grids 1.6–3 m apart, speeds up to 3 m/s, a coincident pair with and one without
    a relative velocity, agents inside Rs whose rows contradict each other."""
    pytest.importorskip("numba")
    from encircle.kernels.barrier import barrier_rows_kernel

    rng = np.random.default_rng(100 + seed)
    pos, vel, u = _rand_states(rng, 150, rng.uniform(1.6, 3.0), rng.uniform(0.3, 3.0))
    pos[1] = pos[0]
    pos[3], vel[3] = pos[2], vel[2]
    ref, fast = _Capture(PRM), _Capture(PRM, rows_kernel=barrier_rows_kernel)
    ref.swarm(u, pos, vel)
    fast.swarm(u, pos, vel)
    r_ref, r_fast = _rows_by_agent(ref.got), _rows_by_agent(fast.got)
    assert sorted(r_fast) == sorted(r_ref) and len(r_ref) > 0
    for a in r_ref:
        np.testing.assert_allclose(r_fast[a], r_ref[a], rtol=0, atol=1e-9)
    assert fast.rows == ref.rows > 0
    assert fast.last_min_h == pytest.approx(ref.last_min_h, abs=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_numba_rows_kernel_gives_the_numpy_commands(seed):
    """With the numba row stage the layer's commands equal the numpy path's to 1e-9, period after period,
    on dense moving states (the same rows, possibly in another order, to the same per-agent solver)."""
    pytest.importorskip("numba")
    from encircle.kernels.barrier import barrier_rows_kernel

    rng = np.random.default_rng(200 + seed)
    pos, vel, u = _rand_states(rng, 150, 3.0, 0.8)
    ref, fast = BrakingBarrier(PRM), BrakingBarrier(PRM, rows_kernel=barrier_rows_kernel)
    for _ in range(4):
        u_ref, u_fast = ref.swarm(u, pos, vel), fast.swarm(u, pos, vel)
        np.testing.assert_allclose(u_fast, u_ref, rtol=0, atol=1e-9)
        pos, vel = pos + 0.05 * vel, vel + 0.05 * u_ref
    assert fast.counters() == ref.counters()
    assert ref.counters()["safety_interventions"] > 0


@pytest.mark.parametrize("path", ["numpy", "numba", "edges"])
def test_agents_at_rest_on_each_other_are_pushed_apart(path):
    """Two agents on the same point at rest (Δp = Δv = 0) get opposite pushes along x (the higher index
    towards +x, as the Hooke filter's coincident rule), in the swarm paths and on the edge path with the
    indices; an identical push for both would leave them together."""
    pos = np.array([[1.0, 2.0, -5.0], [1.0, 2.0, -5.0], [30.0, 0.0, -5.0]])
    vel = np.zeros((3, 3))
    u_nom = np.zeros((3, 3))
    if path == "numba":
        pytest.importorskip("numba")
        from encircle.kernels.barrier import barrier_rows_kernel

        u = BrakingBarrier(PRM, rows_kernel=barrier_rows_kernel).swarm(u_nom, pos, vel)
    elif path == "numpy":
        u = BrakingBarrier(PRM).swarm(u_nom, pos, vel)
    else:
        recv, src = np.array([0, 1]), np.array([1, 0])
        u = BrakingBarrier(PRM).edges(u_nom[:2], pos[:2], vel[:2], recv, pos[src], vel[src], own_ids=np.array([0, 1]), nb_ids=src)
    assert u[0, 0] < -1e-3 and u[1, 0] > 1e-3, u
    np.testing.assert_allclose(u[0, 1:], 0.0, atol=1e-12)
    np.testing.assert_allclose(u[0], -u[1], atol=1e-12)
