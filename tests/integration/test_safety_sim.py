"""The safety layer on top of every method (simulator): a head-on crossing where the method's own
avoidance is off (or weak) stays outside Rs with ``avoidance.safety: braking-barrier``, and crashes with
``none``; and the layer's counters reach metrics.json."""

from __future__ import annotations

import pytest

from encircle.config.scenario import load_scenario_dict
from encircle.experiments.metrics import compute_metrics
from encircle.sim.runner import simulate


def _head_on(method: str, avoidance: str, safety: str, cap: float = 3.0):
    d = {
        "name": "head-on",
        "seed": 0,
        "duration_s": 10.0,
        "method": method,
        "vehicle": {"model": "point_mass"},
        "avoidance": {"method": avoidance, "safety": safety},
        "noise": {"position_sigma_m": [0, 0], "velocity_sigma_mps": 0},
        "targets": [{"id": "T", "trajectory": {"type": "static", "position_m": [0, 0]}}],
        "agents": [{"id": "a", "start_m": [-6, 0], "altitude_m": 5}, {"id": "b", "start_m": [6, 0.2], "altitude_m": 5}],
        "groups": [{"id": "G", "target": "T", "agents": ["a", "b"], "topology": "ring"}],
        "phases": [
            {"t_start_s": 0, "speed_cap_mps": cap, "formations": {"G": {"type": "offsets", "offsets_m": [[6, 0], [-6, 0]]}}}
        ],
        "log": {"animation": False, "plots": False},
    }
    return simulate(load_scenario_dict(d))


@pytest.mark.parametrize("method", ["proposed", "apf", "leader-follower", "orca"])
def test_barrier_on_top_of_any_method(method):
    avoidance = "none" if method == "proposed" else "hooke"  # proposed: its avoidance off, the layer alone
    on = _head_on(method, avoidance, "braking-barrier")
    assert on.collisions_rs == 0 and on.min_distance_m >= 1.3 - 1e-3, (method, on.min_distance_m)
    m = compute_metrics(on)
    assert m["avoidance"]["safety"] == "braking-barrier" and m["avoidance"]["safety_interventions"] > 0
    if method == "proposed":
        off = _head_on(method, avoidance, "none")
        assert off.min_distance_m < 1.3 and off.collisions_rs > 0
