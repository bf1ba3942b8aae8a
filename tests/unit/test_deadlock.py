"""Deadlock detection and resolution (control/deadlock.py): the pure rule, its use per agent over received
neighbour states, and the closed loop on the symmetric jams the paper's law cannot leave."""

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from encircle.cli.main import app
from encircle.config.scenario import load_scenario_dict
from encircle.control.deadlock import DeadlockParams, DeadlockResolver, DeadlockState, deadlock_step, right_of
from encircle.control.law import Neighbours
from encircle.experiments.metrics import compute_metrics
from encircle.sim.runner import simulate

P = DeadlockParams(near_m=2.2, err_min_m=0.5, window_s=1.0, progress_m=0.25, bias_mps2=1.5, hold_s=0.5)
DT = 0.05


def _run(p, steps, to_slot, crowded, tracking=None):
    m = len(to_slot(0) if callable(to_slot) else to_slot)
    st = DeadlockState.fresh(m)
    tracking = np.ones(m, bool) if tracking is None else tracking
    out = []
    for k in range(steps):
        ts = to_slot(k) if callable(to_slot) else to_slot
        b, st, fired = deadlock_step(p, st, to_slot=ts, tracking=tracking, crowded=crowded, dt=DT)
        out.append((b, fired))
    return out, st


def test_right_of_is_to_the_right_seen_from_above_in_ned():
    d = np.array([[1.0, 0, 0], [0, 2.0, 0], [-1.0, 0, 0.5], [0, 0, 1.0]])
    r = right_of(d)
    np.testing.assert_allclose(r[:, :2], [[0, 1], [-1, 0], [0, -1], [0, 0]], atol=1e-15)  # N → E, E → S, S → W
    assert np.all(r[:, 2] == 0)


def test_a_stuck_crowded_agent_fires_after_the_window_and_biases_to_the_right_for_hold_s():
    to_slot = np.array([[4.0, 0.0, 0.0]])  # slot 4 m north, no progress
    out, _ = _run(P, 70, to_slot, crowded=np.array([True]))
    fired = [k for k, (_, f) in enumerate(out) if f[0]]
    w, h = round(P.window_s / DT), round(P.hold_s / DT)
    assert fired[0] == w - 1  # the window has run out
    biased = [k for k, (b, _) in enumerate(out) if np.any(b != 0)]
    assert biased[:h] == list(range(w - 1, w - 1 + h))  # hold_s of bias from the period it fired
    np.testing.assert_allclose(out[w - 1][0], [[0.0, P.bias_mps2, 0.0]])  # east: right of north
    assert fired[1] - (w - 1 + h) in (w - 1, w, w + 1)  # a new window after the hold, still stuck: fires again


def test_no_fire_without_a_neighbour_near_near_the_slot_or_while_progressing():
    stuck = np.array([[4.0, 0.0, 0.0]])
    out, _ = _run(P, 60, stuck, crowded=np.array([False]))  # nobody near: a slow approach is not a deadlock
    assert not any(f[0] for _, f in out)
    out, _ = _run(P, 60, np.array([[0.4, 0.0, 0.0]]), crowded=np.array([True]))  # within err_min of the slot
    assert not any(f[0] for _, f in out)
    out, _ = _run(P, 60, lambda k: np.array([[6.0 - 0.03 * k, 0.0, 0.0]]), crowded=np.array([True]))
    assert not any(f[0] for _, f in out)  # 0.3 m closer every 0.5 s: progress resets the window
    out, _ = _run(P, 60, stuck, crowded=np.array([True]), tracking=np.array([False]))  # no slot to track
    assert not any(f[0] for _, f in out) and not any(np.any(b) for b, _ in out)


def test_bias_ends_when_the_agent_reaches_its_slot():
    seq = [np.array([[4.0, 0, 0]])] * 20 + [np.array([[0.3, 0, 0]])] * 5
    out, st = _run(P, len(seq), lambda k: seq[k], crowded=np.array([True]))
    assert np.any(out[19][0]) and not np.any(out[20][0])
    assert st.left[0] == 0 and not np.isfinite(st.best[0])


def test_per_agent_resolvers_on_received_neighbours_equal_the_swarm_resolver():
    """Each agent process keeps its own state and sees only the neighbours it received: the same biases,
    period by period, as one resolver over the whole swarm (a perfect transport)."""
    rng = np.random.default_rng(3)
    n, K = 6, 80
    pos0 = rng.uniform(-3, 3, (n, 3))
    pos0[:, 2] = -5
    slots = -pos0 * np.array([1, 1, 0])  # swaps through the centre
    swarm = DeadlockResolver(P, DT)
    agents = [DeadlockResolver(P, DT) for _ in range(n)]
    total = 0
    for k in range(K):
        pos = pos0 + 0.002 * k * rng.normal(size=(n, 3))  # jittering in place: stuck
        tracking = np.ones(n, bool)
        b_all = swarm.bias(pos, slots - pos, tracking)
        for i in range(n):
            others = np.delete(np.arange(n), i)
            nb = Neighbours(np.zeros(n - 1, np.intp), pos[others], np.zeros((n - 1, 3)))
            b_i = agents[i].bias(pos[i : i + 1], (slots - pos)[i : i + 1], tracking[i : i + 1], nb)
            np.testing.assert_array_equal(b_i[0], b_all[i])
        total += int(np.any(b_all != 0))
    assert total > 0  # the agents did get stuck and biased
    assert swarm.counters()["events"] == sum(a.counters()["events"] for a in agents)


def _swap(points, deadlock=True, duration=40.0):
    agents = [{"id": f"a{i}", "start_m": list(p), "altitude_m": 5.0} for i, p in enumerate(points)]
    return {
        "name": "jam",
        "seed": 0,
        "duration_s": duration,
        "vehicle": {"model": "point_mass"},
        "avoidance": {"deadlock": {"enabled": deadlock}},
        "noise": {"position_sigma_m": [0, 0], "velocity_sigma_mps": 0},  # exact symmetry: nothing breaks it by chance
        "targets": [{"id": "T", "trajectory": {"type": "static", "position_m": [0, 0]}}],
        "agents": agents,
        "groups": [{"id": "G", "target": "T", "agents": [a["id"] for a in agents], "topology": "ring"}],
        "phases": [
            {
                "t_start_s": 0,
                "speed_cap_mps": 1.2,
                "formations": {"G": {"type": "offsets", "offsets_m": [[-x, -y] for x, y in points]}},
            }
        ],
        "log": {"animation": False, "plots": False},
    }


JAMS = {
    "head-on pair": [(-6.0, 0.0), (6.0, 0.0)],
    "four-way": [(6.0, 0.0), (0.0, 6.0), (-6.0, 0.0), (0.0, -6.0)],
}


@pytest.mark.parametrize("jam", JAMS)
def test_symmetric_jams_stay_stuck_with_the_paper_law_and_are_resolved(jam):
    plain = compute_metrics(simulate(load_scenario_dict(_swap(JAMS[jam], deadlock=False))))
    assert plain["encirclement_time_s"] is None and plain["final_max_tracking_error_m"] > 5.0  # stuck for 40 s
    assert plain["deadlock"] == {"enabled": False}
    m = compute_metrics(simulate(load_scenario_dict(_swap(JAMS[jam]))))
    assert m["encirclement_time_s"] is not None and m["encirclement_time_s"] < 25.0
    assert m["collisions"] == 0 and m["min_distance_m"] > 1.3
    n = len(JAMS[jam])
    assert m["deadlock"]["events"] >= n and m["deadlock"]["agents"] == n and m["deadlock"]["bias_agent_s"] > 0


def test_three_way_jam_is_resolved_sooner():
    pts = [(6 * math.cos(a), 6 * math.sin(a)) for a in (0, 2 * math.pi / 3, 4 * math.pi / 3)]
    plain = compute_metrics(simulate(load_scenario_dict(_swap(pts, deadlock=False))))
    m = compute_metrics(simulate(load_scenario_dict(_swap(pts))))
    assert m["deadlock"]["events"] >= 3
    assert m["encirclement_time_s"] < plain["encirclement_time_s"] - 5.0 and m["collisions"] == 0


def test_deadlock_counts_are_in_metrics_json(tmp_path):
    path = tmp_path / "jam.yaml"
    import yaml

    path.write_text(yaml.safe_dump(_swap(JAMS["head-on pair"], duration=20.0)))
    r = CliRunner().invoke(app, ["run", str(path), "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    d = json.loads((tmp_path / "out" / "metrics.json").read_text())["deadlock"]
    assert d["enabled"] is True and d["events"] >= 2 and d["agents"] == 2
