"""Transport interface, in-process bus, neighbour table, and the distributed agents on the in-process bus
(no broker needed: virtual clock, a few seconds of CPU). Point-mass vehicles to save CPU."""

from __future__ import annotations

import numpy as np
import pytest

from encircle.comms.messages import Mode
from encircle.comms.transport import (
    InProcessBus,
    NeighbourTable,
    Transport,
    renormalize_weights,
    topic_matches,
)
from encircle.config.scenario import load_scenario
from encircle.experiments.metrics import compute_metrics
from encircle.sim.mission import build_mission
from encircle.sim.runner import simulate
from encircle.swarm.agent import AgentOptions, LockstepBarrier, agent_neighbours
from encircle.swarm.faults import FaultPlan, LinkImpairment, parse_kill, parse_outage
from encircle.swarm.ground import parse_command
from encircle.swarm.launcher import in_process_result, run_in_process

NOISE_OFF = {"noise.position_sigma_m": [0.0, 0.0], "noise.velocity_sigma_mps": 0.0}


def scenario(duration=15.0, **more):
    return load_scenario("paper-encircle-5v1", {"duration_s": duration, "vehicle.model": "point_mass", **more})


class Clock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


# ----------------------------------------------------------------------------------------- bus


def test_topic_matching():
    assert topic_matches("encircle/s/state/+", "encircle/s/state/3")
    assert topic_matches("encircle/s/#", "encircle/s/cmd/agent/2")
    assert not topic_matches("encircle/s/state/1", "encircle/s/state/12")


def test_in_process_delay_jitter_loss_and_protocol():
    clk = Clock()
    bus = InProcessBus(clk)
    a = bus.endpoint("a")
    b = bus.endpoint("b", impairment=LinkImpairment(delay_s=0.1, jitter_s=0.02, seed=1))
    assert isinstance(a, Transport) and isinstance(b, Transport)
    b.subscribe("x/+")
    a.publish("x/1", b"hello")
    assert b.poll() == []
    clk.t += 0.099
    assert b.poll() == []
    clk.t += 0.025
    got = b.poll()
    assert len(got) == 1 and got[0][1:] == ("x/1", b"hello") and 100.1 <= got[0][0] <= 100.12
    # loss rate
    c = bus.endpoint("c", impairment=LinkImpairment(loss=0.2, seed=3))
    c.subscribe("y")
    for _ in range(5000):
        a.publish("y", b"p")
    n = len(c.poll())
    assert abs(n / 5000 - 0.8) < 0.02


def test_in_process_range_retained_will_and_outage():
    clk = Clock()
    bus = InProcessBus(clk, range_m=10.0)
    pa, pb = np.zeros(3), np.array([5.0, 0, 0])
    a = bus.endpoint("a", position=lambda: pa)
    b = bus.endpoint("b", position=lambda: pb)
    b.subscribe("t")
    a.publish("t", b"1")
    pb[0] = 20.0
    a.publish("t", b"2")
    assert [p for _, _, p in b.poll()] == [b"1"] and bus.out_of_range == 1
    # retained with expiry, delivered to a later subscriber until it expires
    a.publish("r", b"kept", retain=True, expiry_s=5)
    c = bus.endpoint("c")
    c.subscribe("r")
    assert [p for _, _, p in c.poll()] == [b"kept"]
    clk.t += 6
    d = bus.endpoint("d")
    d.subscribe("r")
    assert d.poll() == []
    # last will on kill
    c.subscribe("will")
    a.set_will("will", b"gone")
    a.kill()
    assert [p for _, _, p in c.poll()] == [b"gone"]
    # broker down: nothing delivered
    e = bus.endpoint("e")
    c.subscribe("z")
    bus.set_down(True)
    assert not e.connected
    e.publish("z", b"lost")
    bus.set_down(False)
    e.publish("z", b"ok")
    assert [p for _, _, p in c.poll()] == [b"ok"]


def test_fault_parsing():
    assert parse_kill(["2@8", "0@1.5"]) == {2: 8.0, 0: 1.5}
    assert parse_outage("6:9") == (6.0, 9.0)
    with pytest.raises(ValueError):
        parse_outage("9:6")
    plan = FaultPlan(kill={1: 3.0}, broker_outage=(5.0, 8.0))
    assert [e[1] for e in plan.events()] == ["kill", "broker_stop", "broker_start"]
    c = parse_command("10:formation:group=0:name=circle,radius_m=4")
    assert c["kind"] == "formation" and c["formation"].params == {"radius_m": 4.0}


# ----------------------------------------------------------------------------------------- neighbour table


def test_neighbour_table_newest_extrapolation_staleness_events():
    tab = NeighbourTable([1, 2], max_age_s=0.25)
    assert tab.update(1, 5, 10.0, [0, 0, 0], [1, 0, 0])
    assert not tab.update(1, 4, 9.95, [9, 9, 9], [0, 0, 0])  # older: ignored
    assert not tab.update(7, 0, 10.0, [0, 0, 0], [0, 0, 0])  # not a neighbour
    v = tab.view(10.1)
    k = v.select([1])[0]
    assert v.fresh[k] and np.allclose(v.pos[k], [0.1, 0, 0]) and np.isclose(v.age[k], 0.1)
    assert not v.fresh[v.select([2])[0]]  # never heard
    v = tab.view(10.3)  # 0.3 s old: leaves
    assert not v.fresh[k]
    tab.update(1, 6, 10.3, [0.3, 0, 0], [1, 0, 0])
    tab.view(10.3)
    assert [e[2] for e in tab.events] == ["joined", "left", "rejoined"]


def test_renormalized_weights_keep_in_degree():
    w = np.array([1.0, 2.0, 1.0])
    out = renormalize_weights(w, np.array([True, False, True]))
    assert out[1] == 0 and np.isclose(out.sum(), w.sum()) and np.isclose(out[0], out[2])
    assert np.all(renormalize_weights(w, np.zeros(3, bool)) == 0)


def test_lockstep_barrier():
    b = LockstepBarrier([1, 3])
    b.add(1, 0, [1, 0, 0], [0, 0, 0])
    assert b.missing(0) == [3]
    b.add(3, 0, [3, 0, 0], [0, 0, 0])
    b.add(3, 1, [4, 0, 0], [0, 0, 0])  # one period ahead
    v = b.view(0)
    assert np.allclose(v.pos[:, 0], [1, 3]) and v.fresh.all() and np.all(v.age == 0)
    assert b.missing(1) == [1]


def test_neighbour_sets_subscribe_per_topic():
    m = build_mission(scenario())
    assert agent_neighbours(m, 0, "swarm") == [1, 2, 3, 4]
    ring = set(int(j) for j in m.edges.src[m.edges.recv == 0])
    assert ring <= set(agent_neighbours(m, 0, "group"))


# ----------------------------------------------------------------------------------------- agents in process


def test_in_process_swarm_equals_simulation(tmp_path):
    """Zero delay/loss: the agents (same law functions, M = 1, received states) reproduce simulate()."""
    scn = scenario(15.0, **NOISE_OFF)
    sim = simulate(scn)
    run = run_in_process(scn, record=tmp_path / "r.encrec")
    res = in_process_result(run)
    diff = np.linalg.norm(res.log.pos - sim.log.pos, axis=2).max()
    assert diff < 1e-6, diff
    a, b = compute_metrics(sim), compute_metrics(res)
    assert a["encirclement_time_s"] == b["encirclement_time_s"]
    assert abs(a["min_distance_m"] - b["min_distance_m"]) < 1e-6


def test_in_process_loss_and_delay_no_collision_encircles(tmp_path):
    scn = scenario(20.0)
    run = run_in_process(scn, faults=FaultPlan(loss=0.2, delay_s=0.1, jitter_s=0.0, seed=1), record=tmp_path / "r.encrec")
    res = in_process_result(run)
    m = compute_metrics(res)
    assert m["collisions"] == 0 and m["min_distance_m"] > scn.avoidance.Rs_m
    assert m["encirclement_time_s"] is not None
    for a in run.agents:  # older than 0.25 s: only in the avoidance (test_stale_neighbours.py), never forgotten
        assert np.nanmax(a.log.max_age) <= a.opt.avoid_keep_s
        assert not [e for e in a.events if e["event"] == "neighbour_forgotten"]


def test_in_process_kill_flags_lost_and_will(tmp_path):
    scn = scenario(12.0)
    run = run_in_process(scn, faults=FaultPlan(kill={2: 6.0}), record=tmp_path / "r.encrec")
    gs = run.ground
    lost = [e for e in gs.events if e["event"] == "lost" and e["id"] == 2]
    assert lost and 6.0 <= lost[0]["t"] <= 8.0
    assert any(e["event"] == "will" and e["id"] == 2 for e in gs.events)
    assert all(a.mode == Mode.TRACKING for a in run.agents if a.i != 2)
    ev = [e for e in run.agents[0].events if e["event"] == "neighbour_left"]
    assert ev and ev[0]["neighbour"] == 2 and 6.0 <= ev[0]["t"] <= 6.4
    res = in_process_result(run)
    assert res.collisions_rs == 0


def test_in_process_outage_hold_then_resume(tmp_path):
    scn = scenario(12.0)
    run = run_in_process(scn, faults=FaultPlan(broker_outage=(5.0, 8.0)), record=tmp_path / "r.encrec")
    for a in run.agents:
        modes = [(e["t"], e["mode"], e["reason"]) for e in a.events if e["event"] == "mode"]
        hold = [t for t, mo, r in modes if r == "comms_silent"]
        back = [t for t, mo, r in modes if r == "comms_back"]
        assert hold and 5.5 <= hold[0] <= 5.65, modes
        assert back and 8.0 <= back[0] <= 8.2, modes
        T = scn.control.period_s
        k0, k1 = int(round(hold[0] / T)), int(round(7.9 / T))
        drift = np.linalg.norm(a.log.pos[k0:k1, :2] - a.log.pos[k0, :2], axis=1)
        assert drift.max() < 0.6 and np.linalg.norm(a.log.vel[k1, :2]) < 0.25, (drift.max(), a.log.vel[k1])  # holding
        assert np.nanmax(a.log.max_age) <= a.opt.avoid_keep_s  # the silent neighbours stayed in the avoidance
    assert in_process_result(run).collisions_rs == 0


def test_in_process_failsafes_land_geofence_and_commands(tmp_path):
    # ground station silent from t = 1 s: land after 10 s
    scn = scenario(13.0)
    run = run_in_process(scn, ground_down=(1.0, 99.0))
    for a in run.agents:
        land = [e for e in a.events if e["event"] == "mode" and e["mode"] == "LANDING"]
        assert land and land[0]["reason"] == "ground_station_silent" and 10.8 <= land[0]["t"] <= 11.1  # last heartbeat at 0.8 s
    # geofence: a 9 m fence, the target wanders out of it
    opt = AgentOptions(geofence_radius_m=9.0)
    run = run_in_process(scenario(15.0), options=opt)
    breached = [a for a in run.agents if any(e["event"] == "geofence_breach" for e in a.events)]
    assert breached and all(a.mode == Mode.RETURNING for a in breached)
    # commands with acks: return one agent, land everyone, a formation change for the group
    run = run_in_process(
        scenario(14.0), commands=["4:formation:group=0:name=circle,radius_m=4", "6:return:agent=1", "9:land:all"]
    )
    gs = run.ground
    assert all(p.done_at is not None for p in gs.pending.values()), gs.summary()["commands"]
    assert [a.mode for a in run.agents] == [Mode.LANDING] * 5 or all(a.mode in (Mode.LANDING, Mode.LANDED) for a in run.agents)
    assert any(e["event"] == "mode" and e["mode"] == "RETURNING" for e in run.agents[1].events)


def test_commands_are_retried_until_acked(tmp_path):
    """40 % loss on the agents' links: the ground station re-sends until every agent has acknowledged."""
    run = run_in_process(scenario(6.0), faults=FaultPlan(loss=0.4, seed=5), commands=["1:lock:all:target=0"])
    p = next(iter(run.ground.pending.values()))
    assert p.done_at is not None and set(p.acks) == set(range(5))
    cmds = [e for a in run.agents for e in a.events if e["event"] == "command"]
    assert len(cmds) == 5  # each agent ran it once, however often it was sent


# ------------------------------------------------------------------------------------------ slow estimates


def _est(t_capture: float, t_recv: float, n: float, v: float = 1.0, source: int = 0):
    from encircle.perception.fusion import SourceEstimate

    P = np.diag([0.04, 0.04, 0.01, 0.01])
    return SourceEstimate(source, 7, t_capture, np.array([n, 15.0, v, 0.0]), P, t_recv)


def _watch(latency_s: float):
    from encircle.perception.fusion import TrackFuser
    from encircle.swarm.recon import ReceptionWatch

    f = TrackFuser(ReceptionWatch.fusion_config(1.0, latency_s), cues=np.array([[0.0, 15.0]]))
    return ReceptionWatch(f, 1.0, latency_s)


def test_slow_estimates_are_predicted_from_their_capture_time_not_lost_on_arrival():
    """A detector 1.5 s behind, one frame every 2 s (YOLO on a loaded onboard computer): between two frames
    the target is still tracked, predicted from the frame's capture time; with the capture-age rule alone
    (the fuser's 1 s) it was lost on arrival."""
    w = _watch(3.0)
    for k in range(4):
        tc = 2.0 * k
        w.add(_est(tc, tc + 1.5, n=1.0 * tc))  # the car moves at 1 m/s along n
        p, v, _, status = w.target_state(0, tc + 1.5 + 0.9)  # 0.9 s after the arrival, 2.4 s after the capture
        assert status == "tracking", (k, status)
        assert p[0] == pytest.approx(tc + 2.4, abs=0.05) and v[0] == pytest.approx(1.0, abs=1e-6)
    # no frame any more (the last captured at 6 s, arrived at 7.5 s; silence allowed 3 x 2 s, at most 4 s):
    # lost once the newest frame is older than 1 s + 3 s of latency allowance
    assert w.target_state(0, 9.9)[3] == "tracking"
    assert w.target_state(0, 10.1)[3] == "lost"
    old = _watch(0.0)  # the capture-age rule alone: an estimate 1.5 s old is lost when it arrives
    old.add(_est(0.0, 1.5, n=0.0))
    assert old.target_state(0, 1.5)[3] == "lost"


def test_a_fast_source_that_falls_silent_is_lost_after_one_second():
    """20 Hz estimates that stop (a killed reconnaissance agent): lost 1 s after the last one arrived."""
    w = _watch(0.5)
    for k in range(40):
        t = 0.05 * k
        w.add(_est(t, t + 0.03, n=t))
    t_last = 0.05 * 39 + 0.03
    assert w.target_state(0, t_last + 0.95)[3] == "tracking"
    assert w.target_state(0, t_last + 1.05)[3] == "lost"


def test_validators_take_estimates_as_late_as_the_latency_allowance():
    """An agent of a YOLO scenario accepts a TARGET message 2.5 s after its capture time (it is predicted);
    one of a camera-model scenario rejects it as stale (allowance 0.5 s: 1.5 s)."""
    from encircle.comms.messages import TargetEstimateMessage, encode
    from encircle.comms.topics import target_topic
    from encircle.comms.transport import InProcessBus
    from encircle.swarm.agent import Agent
    from encircle.swarm.recon_timing import latency_allowance

    clock = [1.7e9]
    for over, ok in (({"perception.detector": "yolo", "perception.yolo.sources": ["r2"]}, True), ({}, False)):
        scn = load_scenario("paper-localize-track", {"duration_s": 2.0, **over})
        assert latency_allowance(scn) == (3.0 if ok else 0.5)
        a = Agent(scn, 3, InProcessBus(lambda: clock[0]).endpoint("h1"), AgentOptions(targets="fused"))
        msg = TargetEstimateMessage(
            1,
            0,
            1,
            clock[0] - 2.5,
            (1.0, 15.0, 0.0),
            (1.0, 0.0, 0.0),
            (0.04,) + (0.0,) * 3 + (0.04,) + (0.0,) * 2 + (0.01, 0.0, 0.01),
        )
        res = a.validator.validate(target_topic("encircle", 1), encode(msg))
        assert res.ok is ok, (over, res.reason)


def test_stop_loop_survives_the_network_thread_ending_meanwhile():
    """paho's loop_stop checks its thread, then joins it; the thread sets it to None as it ends (after a
    DISCONNECT). stop_loop takes that race's AttributeError for what it is, and only that one."""
    from encircle.comms.mqtt_client import stop_loop

    class Ended:  # the thread ended between loop_stop's check and its join
        _thread = None

        def loop_stop(self):
            raise AttributeError("'NoneType' object has no attribute 'join'")

    class Broken(Ended):  # an AttributeError with the thread still there is a real error
        _thread = object()

    stop_loop(Ended())
    with pytest.raises(AttributeError):
        stop_loop(Broken())
