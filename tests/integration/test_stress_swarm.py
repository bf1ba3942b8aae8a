"""The deadlock rule over MQTT: agent processes over a real mosquitto broker resolve a symmetric jam as the
simulator does (each agent on its own state and the neighbours it received)."""

import pytest

from encircle.config.scenario import load_scenario_dict
from encircle.experiments.metrics import compute_metrics
from encircle.sim.runner import simulate


def _head_on_pair(duration: float) -> dict:
    pts = [(-6.0, 0.0), (6.0, 0.0)]  # exactly on one line, noise off: the paper's law stays stuck
    agents = [{"id": f"a{i}", "start_m": list(p), "altitude_m": 5.0} for i, p in enumerate(pts)]
    return {
        "name": "jam",
        "seed": 0,
        "duration_s": duration,
        "vehicle": {"model": "point_mass"},
        "noise": {"position_sigma_m": [0, 0], "velocity_sigma_mps": 0},
        "targets": [{"id": "T", "trajectory": {"type": "static", "position_m": [0, 0]}}],
        "agents": agents,
        "groups": [{"id": "G", "target": "T", "agents": ["a0", "a1"], "topology": "ring"}],
        "phases": [
            {
                "t_start_s": 0,
                "speed_cap_mps": 1.2,
                "formations": {"G": {"type": "offsets", "offsets_m": [[6.0, 0.0], [-6.0, 0.0]]}},
            }
        ],
        "log": {"animation": False, "plots": False},
    }


@pytest.mark.broker
@pytest.mark.timeout(180)
def test_deadlock_over_mqtt_lockstep_is_resolved_as_in_the_simulator(tmp_path):
    """The noiseless head-on pair as two agent processes over a real mosquitto broker (lockstep): each agent
    runs the rule on its own state and the neighbour it received; same trajectories and the same firings
    as the simulator."""
    from encircle.comms.broker import MosquittoNotFound, find_mosquitto
    from encircle.swarm.launcher import SwarmRun, run_swarm

    try:
        find_mosquitto()
    except MosquittoNotFound as exc:
        pytest.skip(str(exc))
    scn = load_scenario_dict(_head_on_pair(20.0))
    sim = compute_metrics(simulate(scn))
    m = run_swarm(SwarmRun(scn, tmp_path / "swarm", lockstep=True, plots=False))
    assert sim["deadlock"]["events"] >= 2 and sim["encirclement_time_s"] is not None
    assert m["encirclement_time_s"] == pytest.approx(sim["encirclement_time_s"], abs=1e-9)
    assert m["collisions"] == 0 and abs(m["min_distance_m"] - sim["min_distance_m"]) < 0.01
    assert {k: m["deadlock"][k] for k in ("events", "agents")} == {k: sim["deadlock"][k] for k in ("events", "agents")}
    assert all(a["deadlock"]["events"] >= 1 for a in m["swarm"]["agents"].values())
