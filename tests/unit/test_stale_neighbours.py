"""A late neighbour leaves consensus after ``stale_s`` but stays in collision avoidance (issue 12/13: the
soak run's collision, an agent running late dropped out of its neighbours' avoidance)."""

from __future__ import annotations

import numpy as np
import pytest

from encircle.comms.transport import InProcessBus, NeighbourTable, NeighbourView, avoidance_inputs, renormalize_weights
from encircle.config.scenario import load_scenario
from encircle.control.law import Neighbours
from encircle.sim.mission import build_mission
from encircle.swarm.agent import Agent


def test_late_neighbour_leaves_consensus_not_avoidance():
    tab = NeighbourTable([1, 2], max_age_s=0.25, avoid_age_s=10.0)
    tab.update(1, 0, 100.0, [0.0, 0.0, -5.0], [2.0, 0.0, 0.0])
    tab.update(2, 0, 100.0, [5.0, 0.0, -5.0], [0.0, 0.0, 0.0])
    v = tab.view(100.1)
    assert v.fresh.all() and v.avoid.all()
    np.testing.assert_allclose(v.pos[0], [0.2, 0.0, -5.0])
    tab.update(2, 1, 100.6, [5.0, 0.0, -5.0], [0.0, 0.0, 0.0])  # 2 keeps talking, 1 is late
    v = tab.view(100.7)
    assert not v.fresh[0] and v.avoid[0] and v.fresh[1]
    # extrapolated for stale_s at most: 0.25 s * 2 m/s, not 0.7 s
    np.testing.assert_allclose(v.pos[0], [0.5, 0.0, -5.0])
    np.testing.assert_allclose(renormalize_weights(np.array([1.0, 1.0]), v.fresh), [0.0, 2.0])
    v = tab.view(150.0)  # held / lost: still no kilometres away
    np.testing.assert_allclose(v.pos[0], [0.5, 0.0, -5.0])
    assert not v.avoid[0] and not v.fresh[1]
    assert [(e[1], e[2]) for e in tab.events] == [
        (1, "joined"),
        (2, "joined"),
        (1, "left"),
        (1, "forgotten"),
        (2, "left"),
        (2, "forgotten"),
    ]


def test_avoid_horizon_never_shorter_than_consensus():
    tab = NeighbourTable([1], max_age_s=0.5, avoid_age_s=0.1)
    tab.update(1, 0, 0.0, [0, 0, 0], [0, 0, 0])
    v = tab.view(0.4)
    assert v.fresh[0] and v.avoid[0]


def test_avoidance_inputs_move_a_late_neighbour_towards_the_receiver():
    ids = np.array([1, 2, 3, 4])
    pos = np.array([[4.0, 0, 0], [0, 4.0, 0], [0, 0, 0], [np.nan] * 3])
    vel = np.array([[1.0, 0, 0], [0, 1.0, 0], [1.0, 0, 0], [0, 0, 0]])
    age = np.array([0.1, 0.45, 3.0, np.inf])
    fresh = age <= 0.25
    view = NeighbourView(ids, pos, vel, age, fresh, None, age <= 10.0)
    own = np.array([0.0, 0.0, 0.0])
    rows, p, v = avoidance_inputs(view, own, stale_s=0.25, v_max_mps=3.0, margin_max_m=1.0)
    np.testing.assert_array_equal(rows, [0, 1, 2])
    np.testing.assert_allclose(p[0], [4.0, 0, 0]) and np.testing.assert_allclose(v[0], [1.0, 0, 0])  # fresh: as is
    np.testing.assert_allclose(p[1], [0, 4.0 - 0.6, 0])  # 3 m/s * 0.2 s towards the receiver, at rest
    np.testing.assert_allclose(v[1], 0.0)
    np.testing.assert_allclose(p[2], [0, 0, 0])  # coincident: no direction, not moved
    # the shift is capped and never more than half the distance (the neighbour stays on its side)
    view2 = NeighbourView(ids[:1], np.array([[1.0, 0, 0]]), vel[:1], np.array([5.0]), np.array([False]), None, np.array([True]))
    _, p2, _ = avoidance_inputs(view2, own, 0.25, 3.0, 1.0)
    np.testing.assert_allclose(p2[0], [0.5, 0, 0])
    view3 = NeighbourView(ids[:1], np.array([[3.0, 0, 0]]), vel[:1], np.array([5.0]), np.array([False]), None, np.array([True]))
    _, p3, _ = avoidance_inputs(view3, own, 0.25, 3.0, 1.0)
    np.testing.assert_allclose(p3[0], [2.0, 0, 0])


def test_view_without_avoid_mask_avoids_the_fresh():
    v = NeighbourView(np.array([1, 2]), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2), np.array([True, False]))
    np.testing.assert_array_equal(v.avoid, [True, False])


@pytest.fixture(scope="module")
def scn():
    return load_scenario("paper-encircle-5v1", {"vehicle.model": "point_mass", "duration_s": 2.0})


def test_agent_avoids_a_late_neighbour_with_the_same_law(scn):
    """An agent whose only nearby neighbour is 0.6 s late (out of consensus) is pushed away from it by the
    law, exactly as if the neighbour were fresh at the (moved) position avoidance_inputs gives."""
    m = build_mission(scn)
    bus = InProcessBus(clock=lambda: 1000.0)
    a = Agent(scn, 0, bus.endpoint("h1"), mission=m)
    a.start(1000.0)
    a.begin_period(0)
    p0 = a._meas[0]
    a.table.update(1, 0, 1000.0 - 0.6, p0 + [0.0, 1.0, 0.0], [0.0, 0.0, 0.0])  # 1.0 m east, inside Rs
    view = a.table.view(1000.0)
    k1 = view.select([1])[0]
    assert not view.fresh[k1] and view.avoid[k1]
    x, v_cap = a._law_inputs(a.mode, a._target_states(0.0), a._formation(0.0, a._target_states(0.0), view), view)
    from encircle.control.law import command_step

    rows, p, v = avoidance_inputs(view, p0, a.opt.stale_s, 3.0, a.opt.avoid_margin_max_m)
    with_late = command_step(a.law, x, v_cap, Neighbours(np.zeros(len(rows), np.intp), p, v, view.ids[rows], a._own_id))
    without = command_step(
        a.law, x, v_cap, Neighbours(np.zeros(0, np.intp), np.zeros((0, 3)), np.zeros((0, 3)), view.ids[:0], a._own_id)
    )
    acc_with, acc_without = with_late.setpoint.accel[0], without.setpoint.accel[0]
    assert acc_with[1] < acc_without[1] - 1.0  # pushed west, away from the late neighbour
    a.control(0, view)  # the agent's own period uses it too
    np.testing.assert_allclose(a.log.cmd[0], acc_with)


def test_late_agent_stamps_honestly_and_catches_up(scn):
    """Free-running, started 1 s late: the state is stamped with the time it was measured (not the period's
    nominal time, which would look 1 s old to the neighbours), the overrun is counted and logged, and the
    agent runs the missed periods back to back until it is on time again."""
    import time

    from encircle.comms.messages import decode
    from encircle.comms.topics import state_topic

    bus = InProcessBus(clock=time.time)
    a = Agent(scn, 0, bus.endpoint("h1"))
    ear = bus.endpoint("ear")
    ear.subscribe(state_topic(a.opt.swarm, 0))
    t0 = time.time() - 1.0
    a.start(t0)
    a.run_free()
    got = [(t_rx, decode(p)) for t_rx, _, p in ear.poll()]
    assert len(got) == a.K
    lag = np.array([t_rx - m.timestamp for t_rx, m in got])
    assert lag.max() < 0.1, lag.max()  # every state is as old as its delivery, never ~1 s
    late = np.array([m.timestamp - (t0 + m.seq * a.T) for _, m in got])
    assert late[0] > 0.9 and late[-1] < a.T  # the first measured 1 s after its nominal time; on time at the end
    ev = [e for e in a.events if e["event"] in ("overrun", "caught_up")]
    assert [e["event"] for e in ev] == ["overrun", "caught_up"], ev
    assert 15 <= ev[1]["periods"] < a.K and ev[1]["max_lag_s"] >= 0.9 and a.overruns == ev[1]["periods"]
    assert a.summary()["max_lag_s"] >= 0.9
