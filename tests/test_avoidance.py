"""Hooke's-law avoidance (Eq. 5, DESIGN §3.2): hand-computed values, sign, finiteness, pair search."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.control.avoidance import HookeParams, hooke_pair_accel, hooke_pair_terms, hooke_swarm, pairs_within
from encircle.control.filters import HookeFilter

P = HookeParams()  # paper values Rc 2.2, Rs 1.3, alpha 10, beta 2


def test_paper_values_hand_computed_approaching():
    # i at origin, j 2 m north, j moving towards i at 1 m/s: d = 2, n = (1,0,0), v_ji = (-1,0,0), ddot = -1 < 0
    u = hooke_pair_terms(np.array([[2.0, 0, 0]]), np.array([[-1.0, 0, 0]]), P)[0]
    spring = 10.0 / (2.0 - 1.3) ** 2  # 20.408...
    np.testing.assert_allclose(u, [-spring + 2.0 * -1.0, 0, 0], rtol=1e-12)
    assert u[0] < 0  # pushed away from j (south)


def test_paper_values_hand_computed_moving_apart_spring_only():
    u = hooke_pair_terms(np.array([[0, 1.8, 0]]), np.array([[0, 0.5, 0.0]]), P)[0]
    np.testing.assert_allclose(u, [0, -10.0 / 0.5**2, 0], rtol=1e-12)


def test_outside_rc_is_zero_and_jump_at_rc_for_paper_form():
    just_in = hooke_pair_terms(np.array([[2.2, 0, 0]]), np.zeros((1, 3)), P)[0]
    just_out = hooke_pair_terms(np.array([[2.2 + 1e-9, 0, 0]]), np.zeros((1, 3)), P)[0]
    assert np.all(just_out == 0)
    np.testing.assert_allclose(np.linalg.norm(just_in), 10 / 0.9**2, rtol=1e-9)  # the 12.3 m/s² jump


def test_continuous_form_vanishes_at_rc():
    C = HookeParams(form="continuous")
    d = np.array([2.2 - 1e-6, 2.0, 1.5])
    u = hooke_pair_terms(np.column_stack([d, 0 * d, 0 * d]), np.tile([-1.0, 0, 0], (3, 1)), C)
    assert np.linalg.norm(u[0]) < 1e-3
    # hand value at d = 2.0: spring shifted, damper faded by (Rc-d)/(Rc-Rs) = 0.2/0.9
    expect = -(10 / 0.7**2 - 10 / 0.9**2) + 2.0 * (0.2 / 0.9) * -1.0
    np.testing.assert_allclose(u[1, 0], expect, rtol=1e-12)
    # continuous: no jump at Rc
    grid = np.linspace(2.1, 2.3, 2001)
    ug = hooke_pair_terms(np.column_stack([grid, 0 * grid, 0 * grid]), np.zeros((len(grid), 3)), C)
    assert np.abs(np.diff(ug[:, 0])).max() < 1e-2


def test_finite_at_and_inside_rs():
    d = np.array([1.3, 1.3 + 1e-12, 1.0, 1e-9])
    u = hooke_pair_terms(np.column_stack([d, 0 * d, 0 * d]), np.zeros((4, 3)), P)
    assert np.all(np.isfinite(u))
    np.testing.assert_allclose(np.abs(u[0, 0]), 10 / P.min_gap**2)


def test_params_reject_rs_ge_rc():
    with pytest.raises(ValueError, match="Rs < Rc"):
        HookeParams(Rc=1.0, Rs=1.3)


def _brute(pos, vel, prm):
    N = len(pos)
    out = np.zeros((N, 3))
    for i in range(N):
        for j in range(N):
            if i != j:
                out[i] += hooke_pair_terms((pos[j] - pos[i])[None], (vel[j] - vel[i])[None], prm)[0]
    return out


@pytest.mark.parametrize("form", ["paper", "continuous"])
def test_kdtree_swarm_equals_brute_force(rng, form):
    prm = HookeParams(form=form)
    pos = rng.uniform(0, 8, size=(60, 3))
    pos[:, 2] *= 0.2
    vel = rng.normal(size=(60, 3))
    np.testing.assert_allclose(hooke_swarm(pos, vel, prm), _brute(pos, vel, prm), atol=1e-9)


def test_edge_form_equals_swarm_form(rng):
    pos = rng.uniform(0, 6, size=(30, 3))
    vel = rng.normal(size=(30, 3))
    # every agent receives every other agent (perfect transport)
    r, s = np.nonzero(~np.eye(30, dtype=bool))
    a = hooke_pair_accel(r, pos, vel, pos[s], vel[s], P, 30)
    np.testing.assert_allclose(a, hooke_swarm(pos, vel, P), atol=1e-9)
    f = HookeFilter(P)
    u0 = rng.normal(size=(30, 3))
    np.testing.assert_allclose(f.edges(u0, pos, vel, r, pos[s], vel[s]), f.swarm(u0, pos, vel), atol=1e-9)


def test_pair_search_memory_is_pairs_not_n_squared():
    # 20,000 agents spread out: the k-d tree returns only close pairs
    g = np.random.default_rng(0)
    pos = g.uniform(0, 2000, size=(20000, 3))
    pairs = pairs_within(pos, 2.2)
    assert pairs.shape[1] == 2 and len(pairs) < 1000
    u = hooke_swarm(pos, np.zeros_like(pos), P, pairs)
    assert u.shape == (20000, 3) and np.all(np.isfinite(u))


@settings(max_examples=60, deadline=None)
@given(
    d=st.floats(1.31, 2.2),
    vx=st.floats(-3, 3),
    vy=st.floats(-3, 3),
)
def test_force_never_pulls_towards_neighbour_when_static(d, vx, vy):
    """Spring part always repels; damper only acts when approaching and then also opposes closing."""
    u = hooke_pair_terms(np.array([[d, 0, 0]]), np.array([[vx, vy, 0]]), P)[0]
    spring = 10 / max(d - 1.3, P.min_gap) ** 2
    if vx <= 0:  # approaching (ddot = vx)
        assert u[0] <= -spring + 1e-9  # damper adds to the push away
        assert u[1] == pytest.approx(2.0 * vy)
    else:
        assert u[0] == pytest.approx(-spring)
        assert u[1] == 0
