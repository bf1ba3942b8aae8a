"""A neighbour whose messages arrive late must not drop out of collision avoidance (issue 12/13, the soak
run's collision: an agent running behind the wall clock stamped its states with the nominal period time,
its neighbours saw them older than ``stale_s`` = 0.25 s and stopped avoiding it).

Reproduced deterministically over a real mosquitto: one real agent (h1, free-running on the wall clock,
``Agent.run_free``) and a scripted neighbour h2 that holds position exactly on h1's formation slot and
publishes its state at 20 Hz stamped 0.5 s late (an overrunning agent stamped with its period's nominal
time: older than ``stale_s``, younger than the validator's 1 s), then falls silent for 1.5 s (an agent
frozen by SIGSTOP), then talks again. The ground station's heartbeat comes from the script too. h1 must
stay at least Rs from h2 the whole time (on the code before the fix it flew onto its slot: h2 left its
avoidance with its consensus, min distance ~0 m).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from encircle.comms.broker import INSTALL_HINT, MosquittoBroker, MosquittoNotFound, find_mosquitto
from encircle.comms.messages import LinkStatus, Mode, StateMessage, StatusMessage, encode
from encircle.comms.topics import state_topic, status_topic
from encircle.comms.transport import MqttTransport
from encircle.config.scenario import load_scenario_dict, read_scenario_file, resolve_scenario_path
from encircle.swarm.agent import GS_HEARTBEAT_ID, Agent, AgentOptions


def _have_mosquitto() -> bool:
    try:
        find_mosquitto()
        return True
    except MosquittoNotFound:
        return False


pytestmark = [pytest.mark.broker, pytest.mark.skipif(not _have_mosquitto(), reason=INSTALL_HINT), pytest.mark.timeout(60)]

LATE_S = 0.5  # h2's stamps lag the wall clock by this (> stale_s 0.25 s, < max_state_age_s 1 s)
SILENT = (3.0, 4.5)  # mission time h2 says nothing (SIGSTOP-like)


def two_agent_scenario(duration_s: float):
    data = read_scenario_file(resolve_scenario_path("paper-encircle-5v1"))
    data.update(
        name="late-neighbour",
        duration_s=duration_s,
        vehicle={"model": "point_mass"},
        noise={"position_sigma_m": [0.0, 0.0], "velocity_sigma_mps": 0.0},
        targets=[{"id": "T1", "trajectory": {"type": "static", "position_m": [0.0, 0.0]}}],
        agents=[
            {"id": "h1", "start_m": [-10.0, -1.5], "altitude_m": 5.0},
            {"id": "h2", "start_m": [-10.0, 1.5], "altitude_m": 5.0},
        ],
    )
    data["groups"][0]["agents"] = ["h1", "h2"]
    return load_scenario_dict(data, "late-neighbour")


def test_late_and_silent_neighbour_stays_in_avoidance():
    scn = two_agent_scenario(7.0)
    opt = AgentOptions()
    with MosquittoBroker() as broker:
        tr = MqttTransport("h1", broker.host, broker.port).start()
        pub = MqttTransport("h2-script", broker.host, broker.port).start()
        assert tr.wait_connected(10.0) and pub.wait_connected(10.0)
        agent = Agent(scn, 0, tr, opt)
        t0 = time.time() + 0.5
        # h2 holds on h1's slot: the target's position plus h1's formation offset, at h1's altitude
        ts = agent._target_states(0.0)
        f = agent._formation(0.0, ts, agent.table.view(t0))
        p2 = np.asarray(ts[0][0], float) + f.p[0]
        p2[2] = agent.m.z_ref[0]
        assert np.linalg.norm(p2[:2] - agent.m.start_pos[0, :2]) > 5.0  # h1 has to fly there
        stop = threading.Event()
        sent = {"state": 0}

        def publisher() -> None:
            seq = 0
            while not stop.is_set():
                now = time.time()
                hb = StatusMessage(GS_HEARTBEAT_ID, seq, now, LinkStatus.ONLINE, Mode.IDLE)
                pub.publish(status_topic(opt.swarm, GS_HEARTBEAT_ID), encode(hb))
                t = now - t0
                if not SILENT[0] <= t < SILENT[1]:
                    msg = StateMessage.from_ned(1, seq, now - LATE_S, p2, np.zeros(3), agent._o, Mode.TRACKING)
                    pub.publish(state_topic(opt.swarm, 1), encode(msg))
                    sent["state"] += 1
                seq += 1
                stop.wait(0.05)

        th = threading.Thread(target=publisher, daemon=True)
        th.start()
        time.sleep(0.3)
        try:
            agent.start(t0)
            agent.run_free()
        finally:
            stop.set()
            th.join(2.0)
            tr.close()
            pub.close()
    k_done = agent.k + 1
    pos = agent.log.pos[:k_done]
    d = np.linalg.norm(pos - p2, axis=1)
    rs = scn.avoidance.Rs_m
    print(
        f"\nlate neighbour: min distance {d.min():.3f} m (Rs {rs} m), h1 ends {d[-1]:.2f} m from it, states sent {sent['state']}"
    )
    assert agent.validator.accepted > 50 and sent["state"] > 50
    # late, not rejected (the first ones, queued while h1 waited for t0, may be older than 1 s)
    assert agent.table.updates >= 0.9 * sent["state"], (agent.table.updates, agent.validator.rejections)
    assert d[-1] < 3.0  # h1 did come close (it was drawn to its slot) ...
    assert d.min() >= rs, d.min()  # ... and kept the safety distance
    assert np.all(agent.log.n_fresh[:k_done] == 0)  # h2 was never fresh: it never entered the consensus ...
    assert not [e for e in agent.events if e["event"] == "neighbour_forgotten"]  # ... nor ever left the avoidance
