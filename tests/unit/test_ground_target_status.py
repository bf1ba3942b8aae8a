"""The ground station's target status (swarm/ground.py): a designated target is flagged lost after
``target_lost_s`` of silence during the mission, and not for the silence after the mission's end (the
reconnaissance agents stop then)."""

import numpy as np
import pytest

from encircle.comms.messages import TargetEstimateMessage, encode
from encircle.comms.topics import target_topic
from encircle.comms.transport import InProcessBus
from encircle.config.scenario import load_scenario
from encircle.swarm.ground import GroundStation
from encircle.swarm.launcher import VirtualClock


@pytest.mark.parametrize("mission_end_s", [None, 2.0])
def test_silence_is_a_loss_during_the_mission_not_after_its_end(mission_end_s):
    scn = load_scenario("paper-localize-track")
    clock = VirtualClock()
    bus = InProcessBus(clock)
    gs = GroundStation(scn, bus.endpoint("ground"), swarm="encircle")
    gs.mission_end_s = mission_end_s
    r1 = bus.endpoint("agent-0")
    t0 = clock.t
    gs.start(t0)
    P = TargetEstimateMessage.pack_covariance(np.diag([0.04**2, 0.03**2, 0.02**2, 0.02**2]))
    for k in range(80):  # 4 s: estimates of V1 for the first 2 s, then silence
        t = 0.05 * k
        clock.t = t0 + t
        if t < 2.0:
            msg = TargetEstimateMessage(0, 7, k + 1, t0 + t, (0.6 * t, 0.0, 0.0), (0.6, 0.0, 0.0), P)
            r1.publish(target_topic("encircle", 0), encode(msg))
        gs.step()
    ev = [(e["event"], e["target"], e["t"]) for e in gs.events if e.get("target") == "V1"]
    assert ("target_acquired", "V1") in [e[:2] for e in ev], ev
    lost = [e for e in ev if e[0] == "target_lost"]
    if mission_end_s is None:  # the last estimate at 1.95 s: lost target_lost_s later, within a check period
        assert lost and 1.95 + gs.target_lost_s <= lost[0][2] + 1e-6 <= 1.95 + gs.target_lost_s + 0.15, ev
    else:
        assert not lost, ev
