"""The simulator's glue kernels (issue 16, :mod:`encircle.kernels.glue`) give the numpy expressions they
replace bit for bit, single-thread and ``parallel=True``; the noise drawn ahead on a helper thread
(``OwnStateSensor(prefetch=True)``) is the same stream as drawing it in the period; and a run through the
kernels is the numpy run's, array for array."""

from __future__ import annotations

import numba
import numpy as np
import pytest

import encircle.sim.compiled as C
from encircle.config.scenario import NoiseConfig, load_scenario_dict
from encircle.experiments.swarm_scenario import swarm_scenario
from encircle.kernels import glue
from encircle.sim.runner import simulate
from encircle.sim.sensors import PREFETCH_MIN_N, OwnStateSensor
from encircle.sim.slots import SlotBook

THREADS = min(2, numba.config.NUMBA_NUM_THREADS)


@pytest.fixture
def two_threads():
    old = numba.get_num_threads()
    numba.set_num_threads(THREADS)
    yield THREADS
    numba.set_num_threads(old)


def _rotate_numpy(o, group, c, s, w):
    """``SlotBook._rotate``'s numpy arithmetic after the per-group cos/sin (the reference)."""
    c, s, w = c[group], s[group], w[group]
    o0, o1 = o[:, 0], o[:, 1]
    p, v, a = np.zeros((len(o), 3)), np.zeros((len(o), 3)), np.zeros((len(o), 3))
    p0, p1 = o0 * c - o1 * s, o0 * s + o1 * c
    d0 = -(o0 * s) - o1 * c
    w2 = w * w
    p[:, 0], p[:, 1] = p0, p1
    v[:, 0], v[:, 1] = w * d0, w * p0
    a[:, 0], a[:, 1] = 0.0 * d0 - w2 * p0, 0.0 * p0 - w2 * p1
    return p, v, a


def test_glue_kernels_are_the_numpy_expressions_bit_for_bit(two_threads):
    rng = np.random.default_rng(7)
    M, N = 300, 6000
    idx = rng.integers(0, M, N)
    p, v, a = (rng.normal(0, 50, (M, 3)) for _ in range(3))
    ref = (p[idx], v[idx], a[idx])
    for k in (glue.gather3_kernel, glue.gather3_kernel_parallel):
        for x, y in zip(k(p, v, a, idx), ref):
            np.testing.assert_array_equal(x, y)
    o = rng.normal(0, 8, (N, 2))
    theta = rng.uniform(-40, 40, M)
    w = rng.normal(0, 0.5, M)
    w[::5] = 0.0
    c, s = np.cos(theta), np.sin(theta)
    ref = _rotate_numpy(o, idx, c, s, w)
    for k in (glue.rotate_kernel, glue.rotate_kernel_parallel):
        for x, y in zip(k(o, idx, c, s, w), ref):
            np.testing.assert_array_equal(x, y)
    pos, rho = rng.normal(0, 50, (N, 3)), rng.normal(0, 5, (N, 3))
    hunter = rng.random(N) < 0.8
    slot = p[idx] + rho
    slot[~hunter] = np.nan
    err = np.hypot(pos[:, 0] - slot[:, 0], pos[:, 1] - slot[:, 1])
    for k in (glue.slot_track_kernel, glue.slot_track_kernel_parallel):
        s_k, e_k = k(pos, p, idx, rho, hunter)
        np.testing.assert_array_equal(s_k, slot)
        np.testing.assert_array_equal(e_k, err)
        assert np.isnan(e_k[~hunter]).all() and np.isfinite(e_k[hunter]).all()


def test_slot_book_rotation_through_the_kernel_is_numpys(monkeypatch):
    """``SlotBook._rotate`` with and without the kernel (the glue threshold moved): the same arrays."""
    rng = np.random.default_rng(2)
    o, group = rng.normal(0, 6, (4000, 2)), rng.integers(0, 200, 4000)
    theta, rate = rng.uniform(-9, 9, 200), rng.normal(0, 1, 200)
    monkeypatch.setattr(C, "GLUE_MIN_N", 10**9)
    ref = SlotBook._rotate(o, group, theta, rate)
    monkeypatch.setattr(C, "GLUE_MIN_N", 0)
    for x, y in zip(SlotBook._rotate(o, group, theta, rate), ref):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("rate_hz", [20.0, 7.0])  # every period; held over 3 periods
def test_noise_drawn_ahead_is_the_same_stream(rate_hz):
    n = PREFETCH_MIN_N
    cfg = NoiseConfig(position_rate_hz=rate_hz, attitude_sigma_deg=0.5)
    plain = OwnStateSensor(cfg, n, np.random.default_rng(11), 0.05)
    ahead = OwnStateSensor(cfg, n, np.random.default_rng(11), 0.05, prefetch=True)
    assert ahead._pre is not None and plain._pre is None
    rng = np.random.default_rng(0)
    try:
        for k in range(9):
            pos, vel, eul = (rng.normal(0, 3, (n, 3)) for _ in range(3))
            if k % 2:
                for x, y in zip(plain.measure(pos, vel, eul), ahead.measure(pos, vel, eul)):
                    np.testing.assert_array_equal(x, y)
            else:
                for x, y in zip(plain.measure_pv(pos, vel), ahead.measure_pv(pos, vel)):
                    np.testing.assert_array_equal(x, y)
        with pytest.raises(ValueError):
            ahead.measure_pv(np.zeros((n - 1, 3)), np.zeros((n - 1, 3)))
    finally:
        ahead.close()
    ahead.close()  # idempotent
    assert ahead._pre._thread is None


def test_small_swarms_draw_in_the_period():
    s = OwnStateSensor(NoiseConfig(), 10, np.random.default_rng(0), 0.05, prefetch=True)
    assert s._pre is None


def _run(n: int):
    raw = swarm_scenario(n, duration_s=0.6)
    raw["log"] = {**raw.get("log", {}), "store": "memory"}
    return simulate(load_scenario_dict(raw))


def test_a_run_through_the_glue_kernels_and_the_noise_thread_is_the_numpy_run(monkeypatch):
    """4,000 hunters (noise and the 200 targets' states computed ahead, glue kernels) against the same run with
    all three off: every logged array."""
    import encircle.sim.sensors as S
    import encircle.sim.targets as TG

    res = _run(4000)
    monkeypatch.setattr(C, "GLUE_MIN_N", 10**9)
    monkeypatch.setattr(S, "PREFETCH_MIN_N", 10**9)
    monkeypatch.setattr(TG, "PREFETCH_MIN_TARGETS", 10**9)  # 200 targets: computed ahead in the first run
    ref = _run(4000)
    for k in ("pos", "vel", "euler", "cmd", "slot", "track_err", "nn_dist", "limited", "target_pos"):
        np.testing.assert_array_equal(np.asarray(getattr(res.log, k)), np.asarray(getattr(ref.log, k)), err_msg=k)
    assert res.min_distance_m == ref.min_distance_m
