"""The runner's per-period work vectorized across targets and groups (issue 16): :class:`TargetSet` and
:class:`SlotBook` give the numbers of the per-target / per-group reference functions they replace
(``Trajectory.state`` / ``heading``, ``mission.formation_offsets`` + ``formations.assign_slots``)."""

from __future__ import annotations

import numpy as np
import pytest

from encircle.config.scenario import load_scenario_dict
from encircle.control import formations as F
from encircle.experiments.swarm_scenario import swarm_scenario
from encircle.sim import targets as T
from encircle.sim.mission import build_mission, formation_offsets
from encircle.sim.slots import SlotBook


class _Parabola(T.Trajectory):
    """A user's own trajectory class: evaluated by its own ``state``."""

    def state(self, t):
        return np.array([t, 0.1 * t * t, 0.0]), np.array([1.0, 0.2 * t, 0.0]), np.array([0.0, 0.2, 0.0])


def _mixed_targets():
    return [
        T.Static(np.array([3.0, -4.0]), initial_heading=0.7),
        T.ConstantVelocity(np.array([1.0, 2.0]), np.array([0.5, -0.3]), t0=1.0),
        T.ConstantVelocity(np.array([0.0, 0.0]), np.array([0.0, 0.0])),
        T.Circle(np.array([5.0, 1.0]), 10.0, 1.0, 0.3),
        T.Circle(np.array([0.0, 0.0]), 4.0, 2.0, -1.0, clockwise=True),
        T.SmoothRandom(np.array([0.0, 0.0]), np.array([0.4, 0.4]), 0.5, seed=3),
        T.SmoothRandom(np.array([9.0, 1.0]), np.array([-0.2, 0.1]), 0.3, seed=4, n_modes=5),
        T.Waypoints(np.array([[0, 0], [10, 0], [10, 10]]), 1.0),
        T.Waypoints(np.array([[0, 0], [3, 4], [0, 8], [-2, 1]]), 2.0, loop=True, t0=0.5),
        _Parabola(),
    ]


def test_target_set_equals_each_trajectory():
    """Every kind, including paths of different lengths, a loop, a start wait, the end of a path, a target
    at rest and a user's own class: states and headings (with the at-rest fallback) as the trajectories give them."""
    trs = _mixed_targets()
    ts = T.TargetSet(trs)
    last_ref = [tr.initial_heading for tr in trs]
    last = ts.initial_heading.copy()
    for t in np.r_[0.0, 0.5, np.linspace(0.01, 40.0, 157), 1e3]:
        truth = ts.at(float(t), last)
        for i, tr in enumerate(trs):
            p, v, a = tr.state(float(t))
            np.testing.assert_allclose(truth.p[i], p, rtol=0, atol=1e-12)
            np.testing.assert_allclose(truth.v[i], v, rtol=0, atol=1e-12)
            np.testing.assert_allclose(truth.a[i], a, rtol=0, atol=1e-12)
            psi, psi_dot = tr.heading(float(t), last_ref[i])
            last_ref[i] = psi
            assert truth.psi[i] == pytest.approx(psi, abs=1e-12) and truth.psi_dot[i] == pytest.approx(psi_dot, abs=1e-12)
        last = truth.psi
        assert [s[0].tolist() for s in truth.states] == truth.p.tolist()
    assert ts.at(1e3).v[7].tolist() == [0.0, 0.0, 0.0]  # the end of a one-way path: at rest


def _mixed_formations_scenario():
    """Groups of unequal size; phase 1: rotating circle, arc, lines, world and target-frame offsets."""
    d = swarm_scenario(64, 6, 4.0, two_phases=True)
    g = d["groups"]
    f0, f1 = d["phases"][0]["formations"], d["phases"][1]["formations"]
    f0["G1"]["rotation_deg_s"] = 15.0
    f1["G2"] = {"type": "line_behind", "distance_m": 8.0, "spacing_m": 3.0, "orientation": "abreast"}
    f1["G3"] = {"type": "line_behind", "distance_m": 6.0, "spacing_m": 2.5, "orientation": "column"}
    f1["G4"] = {"type": "offsets", "frame": "world", "offsets_m": [[3.0 * k, 6.0] for k in range(len(g[4]["agents"]))]}
    f1["G5"] = {"type": "offsets", "frame": "target", "offsets_m": [[-6.0, 3.0 * k] for k in range(len(g[5]["agents"]))]}
    d["targets"][0]["trajectory"] = {"type": "static", "position_m": [0.0, 0.0], "heading_deg": 20.0}
    return load_scenario_dict(d)


def _reference_offsets(m, book_perm, last_heading, t, tstates, pos, new_phase, ph):
    """The per-group loop the SlotBook replaced (the runner before issue 16)."""
    N = m.n
    rp, rv, ra = np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3))
    headings = []
    for ti, tr in enumerate(m.targets):
        psi, psi_dot = tr.heading(t, last_heading[ti])
        last_heading[ti] = psi
        headings.append((psi, psi_dot))
    for gi, g in enumerate(m.groups):
        psi, psi_dot = headings[g.target]
        off = formation_offsets(ph.formations[g.id], len(g.members), t, psi, psi_dot)
        if new_phase:
            book_perm[gi] = F.assign_slots(pos[g.members], tstates[g.target][0][None, :] + off.p, ph.assignment)
        sel = book_perm[gi]
        rp[g.members], rv[g.members], ra[g.members] = off.p[sel], off.v[sel], off.a[sel]
    return rp, rv, ra


@pytest.mark.parametrize("shuffle", [False, True])
def test_slot_book_equals_the_per_group_loop(shuffle):
    """Offsets, rates, accelerations and the optimal assignment at both phase starts, for every kind of
    formation; ``shuffle``: agents listed out of group order (and the positions scrambled), so the
    members are not the agents in index order."""
    scn = _mixed_formations_scenario()
    if shuffle:
        d = scn.model_dump(mode="json")
        d["agents"] = d["agents"][::-1]
        scn = load_scenario_dict(d)
    m = build_mission(scn)
    book = SlotBook(m)
    assert book._identity is (not shuffle)
    ref_perm = [np.arange(len(g.members)) for g in m.groups]
    ref_last = [tr.initial_heading for tr in m.targets]
    rng = np.random.default_rng(5)
    prev = -1
    for k in range(0, 80):
        t = 0.05 * k
        truth = book.targets.at(t, book.last_heading)
        pos = m.start_pos + rng.normal(0, 2.0, m.start_pos.shape)
        f = book.offsets(t, truth, pos)
        ph_k = book.phase
        ref = _reference_offsets(m, ref_perm, ref_last, t, truth.states, pos, ph_k != prev, scn.phases[ph_k])
        prev = ph_k
        for got, want in zip((f.p, f.v, f.a), ref):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        assert all(np.array_equal(a, b) for a, b in zip(book.perm, ref_perm))
    assert prev == 1  # both phases were visited


def test_slot_book_takes_the_state_list_an_agent_process_passes():
    """``offsets(t, [(p, v, a), ...], pos)`` (agents over MQTT, the live web view) gives the same offsets."""
    scn = _mixed_formations_scenario()
    m = build_mission(scn)
    a, b = SlotBook(m), SlotBook(m)
    for t in (0.0, 0.05, 2.0, 2.05):
        truth = a.targets.at(t, a.last_heading)
        fa = a.offsets(t, truth, m.start_pos)
        fb = b.offsets(t, [tr.state(t) for tr in m.targets], m.start_pos)
        np.testing.assert_array_equal(fa.p, fb.p)
        np.testing.assert_array_equal(fa.a, fb.a)


def _rows_per_row(log, m, alive):
    """sim/recorded.py's row loop as it was: a TargetSet and a tracking error per row (the reference)."""
    from encircle.sim.distances import nearest_and_close_pairs
    from encircle.sim.targets import TargetTruth

    book, tgt = SlotBook(m), np.where(m.target_of >= 0, m.target_of, 0)
    Rs, contact = m.scenario.avoidance.Rs_m, m.scenario.metrics.contact_distance_m
    out, n = {k: np.array(getattr(log, k)) for k in ("slot", "target_pos", "target_vel", "phase", "track_err", "nn_dist")}, [0, 0]
    for k, t in enumerate(log.t):
        truth = TargetTruth.at(m.targets, float(t))
        pos = log.pos[k]
        slot = truth.p[tgt] + book.offsets(t, truth.states, m.start_pos if k == 0 else pos).p
        slot[~m.hunter] = np.nan
        out["slot"][k], out["target_pos"][k], out["target_vel"][k], out["phase"][k] = slot, truth.p, truth.v, book.phase
        err = np.hypot(pos[:, 0] - slot[:, 0], pos[:, 1] - slot[:, 1])
        err[~alive[k]] = np.nan
        out["track_err"][k] = err
        live = np.nonzero(alive[k])[0]
        if len(live) > 1:
            nn, _, n1, n2 = nearest_and_close_pairs(pos[live], Rs, contact)
            out["nn_dist"][k, live] = nn
            n[0], n[1] = n[0] + n1, n[1] + n2
    return out, n


def test_recorded_rows_are_the_per_row_loops_numbers():
    """A recording's rows (sim/recorded.py ``_slots_and_distances``: one TargetSet, errors in one pass) and
    a run folder's phases (``SlotBook.phases_at``) are those of the per-row code they replace."""
    import copy

    from encircle.sim.recorded import _slots_and_distances
    from encircle.sim.runner import simulate

    res = simulate(load_scenario_dict(swarm_scenario(60, groups=3, duration_s=4.0, two_phases=True, backend="numpy")))
    m = res.mission
    log = copy.deepcopy(res.log)
    K, N = log.pos.shape[:2]
    alive = np.ones((K, N), bool)
    alive[K // 2 :, 1] = False  # an agent lost half-way
    for k in ("slot", "target_pos", "target_vel", "track_err", "nn_dist"):
        getattr(log, k)[...] = np.nan if k != "nn_dist" else np.inf
    ref, n_ref = _rows_per_row(log, m, alive)
    got = _slots_and_distances(log, m, alive)
    for k, v in ref.items():
        np.testing.assert_array_equal(getattr(log, k), v, err_msg=k)
    assert list(got[2:]) == n_ref
    t = np.concatenate([log.t, [0.0, 1.9999999999, 2.0, 1e6]])
    book = SlotBook(m)
    np.testing.assert_array_equal(book.phases_at(t), [book.phase_at(float(x)) for x in t])
    assert len(set(book.phases_at(log.t).tolist())) == len(m.scenario.phases) > 1


def test_target_states_computed_ahead_are_the_same():
    """``TargetSet.prefetch`` (the next period's states on a helper thread): the arrays of computing them in
    the call, for a set of every built-in kind; a prefetch for another time is not used; a set with a
    user's own class does not prefetch (its ``state`` may read what the period changes)."""
    trs = [tr for tr in _mixed_targets() if not isinstance(tr, _Parabola)] * 25  # 225 targets of the built-in kinds
    assert len(trs) >= T.PREFETCH_MIN_TARGETS
    ahead, plain = T.TargetSet(trs), T.TargetSet(trs)
    last = ahead.initial_heading.copy()
    try:
        for k in range(40):
            t = 0.05 * k
            a, b = ahead.at(t, last), plain.at(t, last)
            for x, y in zip((a.p, a.v, a.a, a.psi, a.psi_dot), (b.p, b.v, b.a, b.psi, b.psi_dot)):
                np.testing.assert_array_equal(x, y)
            last = a.psi
            ahead.prefetch(0.05 * (k + 1) if k % 7 else 99.0)  # every 7th a time that does not come
        assert ahead._pool is not None
    finally:
        ahead.close()
    ahead.close()
    assert ahead._pool is None
    own = T.TargetSet(_mixed_targets() * 25)
    own.prefetch(1.0)
    assert own._pool is None and own._ahead is None
