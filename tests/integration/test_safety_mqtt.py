"""The braking-barrier safety layer over MQTT (real mosquitto, one process per agent, lockstep): a
16-agent antipodal swap gives the simulator's trajectories (until the crowd at the centre amplifies
round-off) and its safety result. The agents run the
layer per agent on the neighbour states they received (``command_step`` with ``Neighbours``), the
simulator on shared states (``swarm``); the barrier gives the same commands either way."""

from __future__ import annotations

import numpy as np
import pytest

from encircle.comms.broker import INSTALL_HINT, MosquittoNotFound, find_mosquitto
from encircle.config.scenario import load_scenario_dict
from encircle.experiments.safety_cases import antipodal
from encircle.sim.recorded import build_result
from encircle.sim.runner import simulate
from encircle.swarm.launcher import SwarmRun, run_swarm


def _have_mosquitto() -> bool:
    try:
        find_mosquitto()
        return True
    except MosquittoNotFound:
        return False


pytestmark = [pytest.mark.broker, pytest.mark.skipif(not _have_mosquitto(), reason=INSTALL_HINT), pytest.mark.timeout(600)]


def test_swap_16_over_mqtt_same_safety_result_as_simulation(tmp_path):
    d = antipodal(16, radius_m=6.0, cap=3.0, safety="braking-barrier", duration_s=8.0)
    d["vehicle"]["model"] = "point_mass"  # CPU: 16 processes on a shared machine; the law is the same
    d["noise"] = {"position_sigma_m": [0.0, 0.0], "velocity_sigma_mps": 0.0}
    scn = load_scenario_dict(d)
    sim = simulate(scn)
    assert sim.extra["avoidance"]["safety_interventions"] > 0  # the layer acted in this swap
    out = tmp_path / "swap"
    m = run_swarm(SwarmRun(scn, out, lockstep=True, plots=False, ready_timeout_s=400.0))  # 17 processes start on 2 shared cores
    res = build_result(out / "swarm" / "record.encrec", out / "swarm" / "logs", scn)
    diff_t = np.linalg.norm(res.log.pos - sim.log.pos, axis=2).max(axis=1)
    # the same function: identical until the jam at the centre, where round-off differences (the order of
    # sums over neighbours) grow by the crowd's chaotic dynamics (4 µm at 2.5 s, metres at the end)
    early = sim.log.t <= 2.5
    assert diff_t[early].max() < 1e-3, diff_t[early].max()
    diff = float(diff_t.max())
    assert sim.collisions_rs == 0 and res.collisions_rs == 0 and m["collisions"] == 0
    assert res.min_distance_m >= scn.avoidance.Rs_m and sim.min_distance_m >= scn.avoidance.Rs_m
    assert abs(res.min_distance_m - sim.min_distance_m) < 0.02
    print(f"\n16-agent swap over MQTT: max trajectory difference {diff:.3g} m, min distance {res.min_distance_m:.4f} m")
