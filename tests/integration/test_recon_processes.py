"""The distributed reconnaissance loop as real processes over mosquitto (``encircle swarm`` on
paper-localize-track): every agent process runs with targets=fused, the truth only inside the synthetic
frame source (a read from anywhere else raises TruthAccessError and kills that process, which fails the
run), the reconnaissance agents publish estimates with covariance and the hunters receive them.

Short and on point-mass vehicles so that it runs on 2 shared cores; the figures are in the README
(scripts/recon_figures.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from encircle.comms.broker import INSTALL_HINT, MosquittoNotFound, find_mosquitto
from encircle.config.scenario import load_scenario
from encircle.swarm.launcher import SwarmRun, run_swarm


def _have_mosquitto() -> bool:
    try:
        find_mosquitto()
    except MosquittoNotFound:
        return False
    return True


pytestmark = [pytest.mark.broker, pytest.mark.skipif(not _have_mosquitto(), reason=INSTALL_HINT), pytest.mark.timeout(240)]


def test_processes_run_fused_without_reading_the_truth(tmp_path):
    scn = load_scenario("paper-localize-track", {"duration_s": 4.0, "vehicle.model": "point_mass"})
    out = tmp_path / "run"
    try:
        m = run_swarm(SwarmRun(scn, out, plots=False))
    except RuntimeError as exc:  # a process that crashed (e.g. TruthAccessError) fails the run
        pytest.fail(f"swarm failed: {exc}")
    logs = out / "swarm" / "logs"
    texts = "".join(p.read_text(errors="replace") for p in logs.glob("agent-*.log"))
    assert "TruthAccessError" not in texts and "Traceback" not in texts
    ids = [a.id for a in scn.agents]
    for i, name in enumerate(ids):
        s = json.loads((logs / f"agent-{i}.json").read_text())
        assert s["options"]["targets"] == "fused", name  # the oracle is off in this mode
        if name.startswith("r"):
            assert s["recon"]["published"] > 0 and s["recon"]["source"] == "synthetic", s["recon"]
        else:
            assert s["fusion"]["received"] > 0, (name, s["fusion"])
        # every process measured its own CPU over the mission (the load-independent budget of recon_figures.py)
        c = s["cpu"]
        assert c["cpu_s"] > 0 and 0 < c["cpu_per_sim_s"] < 4 and c["sim_s"] > 3.0 and c["threads_cpu_s"]["main"] > 0, c
        with np.load(logs / f"agent-{i}.npz") as z:  # the clock at each period's start (the real-time criterion)
            st = z["start"][: int(z["k_done"])]
            assert (st > 0).all() and (np.diff(st) > 0).all()
    g = json.loads((out / "swarm" / "ground.json").read_text()) if (out / "swarm" / "ground.json").exists() else {}
    assert not g or g["cpu"]["cpu_s"] > 0
    assert m["swarm"]["broker_cpu"] is not None and m["swarm"]["broker_cpu"]["cpu_s"] >= 0
    assert not g or {r["agent"] for r in g.get("recon", [])} == {"r1", "r2", "r3"}
    assert "localization" in m and set(m["localization"]) == {"V1", "V2", "V3"}
