"""The distributed swarm over a real mosquitto (started by the tests): one process per agent, the ground
station, the launcher. ``paper-encircle-5v1`` shortened (``duration_s``) with ``vehicle.model=point_mass``
to save CPU on a shared 2-core machine; the law and the messages are the same as with the rigid body.

Tolerances (free-running vs the simulation, noise off): encirclement time within 0.5 s, max tracking error
after encirclement within 5 cm, minimum distance within 10 cm, no collision (lockstep: trajectories 5 cm). (With the
default noise the agents draw their own noise, so the runs differ by the noise realization as well.)
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from encircle.comms.broker import INSTALL_HINT, MosquittoNotFound, find_mosquitto
from encircle.comms.recording import iter_events, iter_states, read_record
from encircle.comms.topics import state_topic
from encircle.config.scenario import load_scenario
from encircle.experiments.metrics import compute_metrics
from encircle.sim.recorded import build_result
from encircle.sim.runner import simulate
from encircle.swarm.faults import FaultPlan
from encircle.swarm.launcher import SwarmRun, run_swarm


def _have_mosquitto() -> bool:
    try:
        find_mosquitto()
        return True
    except MosquittoNotFound:
        return False


pytestmark = [pytest.mark.broker, pytest.mark.skipif(not _have_mosquitto(), reason=INSTALL_HINT), pytest.mark.timeout(180)]

NOISE_OFF = {"noise.position_sigma_m": [0.0, 0.0], "noise.velocity_sigma_mps": 0.0}


def scenario(duration, **more):
    return load_scenario("paper-encircle-5v1", {"duration_s": duration, "vehicle.model": "point_mass", **more})


def agent_logs(out):
    return {
        i: json.loads((out / "swarm" / "logs" / f"agent-{i}.json").read_text())
        for i in range(5)
        if (out / "swarm" / "logs" / f"agent-{i}.json").exists()
    }


def test_lockstep_equals_simulation(tmp_path):
    """Zero delay/loss, lockstep: the distributed run is the in-process simulation (same functions)."""
    scn = scenario(15.0, **NOISE_OFF)
    sim = simulate(scn)
    out = tmp_path / "lock"
    m = run_swarm(SwarmRun(scn, out, lockstep=True, plots=False))
    res = build_result(out / "swarm" / "record.encrec", out / "swarm" / "logs", scn)
    diff = np.linalg.norm(res.log.pos - sim.log.pos, axis=2).max()
    assert diff < 0.05, diff
    # the recording alone (lat/lon/alt float64 -> NED) gives the same trajectories
    rec_only = build_result(out / "swarm" / "record.encrec", scenario=scn)
    assert np.linalg.norm(rec_only.log.pos - sim.log.pos, axis=2).max() < 0.05
    ms = compute_metrics(sim)
    assert m["encirclement_time_s"] == pytest.approx(ms["encirclement_time_s"], abs=1e-9)
    assert m["collisions"] == 0 and (out / "metrics.json").exists() and (out / "timeseries.parquet").exists()
    print(f"\nlockstep max trajectory difference: {diff:.3g} m")


def test_free_running_metrics_match_simulation(tmp_path):
    """Free-running at 20 Hz on the wall clock (noise off, so that the only difference is the timing: a
    neighbour state that misses the 20 ms gather window is the previous one extrapolated by its velocity).
    The trajectories are not compared with a hard bound: with the paper's discontinuous Eq. 5 (12.3 m/s²
    step at Rc) one late state during the approach can move a trajectory by ~0.1 m for a second."""
    scn = scenario(12.0, **NOISE_OFF)
    sim = simulate(scn)
    ms = compute_metrics(sim)
    out = tmp_path / "free"
    m = run_swarm(SwarmRun(scn, out, plots=True))
    res = build_result(out / "swarm" / "record.encrec", out / "swarm" / "logs", scn)
    diff = np.linalg.norm(res.log.pos - sim.log.pos, axis=2).max()
    assert m["collisions"] == 0
    assert m["encirclement_time_s"] is not None and ms["encirclement_time_s"] is not None
    assert any(p.suffix == ".png" for p in out.iterdir())
    overruns = [a["overruns"] for a in m["swarm"]["agents"].values()]
    periods = len(overruns) * round(scn.duration_s / scn.control.period_s)
    if sum(overruns) > 0.02 * periods:  # the bounds below are those of timing alone, at real time
        pytest.skip(f"the machine too loaded for real time: {sum(overruns)} overruns in {periods} agent-periods {overruns}")
    d_enc = abs(m["encirclement_time_s"] - ms["encirclement_time_s"])
    d_err = abs(m["max_tracking_error_m"] - ms["max_tracking_error_m"])
    d_min = abs(m["min_distance_m"] - ms["min_distance_m"])
    assert d_enc <= 0.5 and d_err <= 0.05 and d_min <= 0.1, (d_enc, d_err, d_min, overruns)
    print(
        f"\nfree-running vs simulation: trajectories {diff:.3g} m, encirclement {m['encirclement_time_s']} vs {ms['encirclement_time_s']} s, "
        f"max err {m['max_tracking_error_m']:.4f} vs {ms['max_tracking_error_m']:.4f} m, min dist "
        f"{m['min_distance_m']:.4f} vs {ms['min_distance_m']:.4f} m, overruns {overruns}"
    )


def test_loss_and_delay(tmp_path):
    """20 % message loss and 100 ms delay (+ 20 ms jitter) on every agent's incoming link."""
    scn = scenario(16.0)
    out = tmp_path / "loss"
    m = run_swarm(SwarmRun(scn, out, faults=FaultPlan(loss=0.2, delay_s=0.1, jitter_s=0.02, seed=3), plots=False))
    assert m["collisions"] == 0 and m["min_distance_m"] > scn.avoidance.Rs_m
    assert m["encirclement_time_s"] is not None
    for s in agent_logs(out).values():
        assert s["max_used_age_s"] <= s["options"]["avoid_keep_s"]
        assert not [e for e in s["events"] if e["event"] == "neighbour_forgotten"]
    print(f"\n20% loss + 100 ms delay: encirclement {m['encirclement_time_s']} s, min distance {m['min_distance_m']:.3f} m")


def test_agent_killed(tmp_path):
    """Agent 2 is SIGKILLed at t = 6 s (secure broker: credentials + ACL, last will)."""
    scn = scenario(10.0)
    out = tmp_path / "kill"
    m = run_swarm(SwarmRun(scn, out, secure=True, faults=FaultPlan(kill={2: 6.0}), plots=False))
    kill_t = next(e["t"] for e in m["swarm"]["fault_timeline"] if e["event"] == "kill")
    _, recs = read_record(out / "swarm" / "record.encrec")
    lost = [e for e in iter_events(recs) if e["event"] == "lost" and e["id"] == 2]
    assert lost and lost[0]["t"] - kill_t <= 2.0, (lost, kill_t)
    logs = agent_logs(out)
    assert 2 not in logs and all(logs[i]["final_mode"] == "TRACKING" for i in (0, 1, 3, 4))
    assert m["collisions"] == 0 and m["swarm"]["lost_agents"] == ["h3"]
    gs_rej = m["swarm"]["ground_station"]["rejected"]
    assert not gs_rej.get("sender_mismatch") and not gs_rej.get("bad_topic")
    print(
        f"\nagent killed at {kill_t:.2f} s: flagged lost at {lost[0]['t']:.2f} s ({lost[0]['why']}), "
        f"survivors' encirclement {m['swarm'].get('survivors_encirclement_time_s')} s"
    )


def test_broker_outage(tmp_path):
    """Broker stopped at 5 s, started again at 8 s. While down the agents hold position; then everyone
    publishes and receives again within 5.5 s of the stop; stale replays injected after the restart are
    rejected; the silent neighbours stay in the avoidance (at most ``avoid_keep_s`` old), never forgotten."""
    from encircle.comms.mqtt_client import MqttClient

    scn = scenario(12.0)
    out = tmp_path / "outage"
    captured: list[bytes] = []
    injected = {"n": 0}

    def attacker(setup, t0):
        c = MqttClient("replayer", setup.host, setup.port, on_message=lambda t, p: captured.append(p))
        c.subscribe(state_topic("encircle", 0))
        c.start()
        while time.time() < t0 + 9.5:
            time.sleep(0.05)
        c.paho.unsubscribe(state_topic("encircle", 0))
        for p in captured[:60]:  # states of about t = 0..3 s, replayed at t = 9.5 s
            c.publish(state_topic("encircle", 0), p)
            injected["n"] += 1
        time.sleep(0.5)
        c.stop()

    m = run_swarm(SwarmRun(scn, out, faults=FaultPlan(broker_outage=(5.0, 8.0)), plots=False, on_start=attacker))
    tl = {e["event"]: e["t"] for e in m["swarm"]["fault_timeline"]}
    t_stop, t_start = tl["broker_stop"], tl["broker_start"]
    logs = agent_logs(out)
    assert len(logs) == 5
    T = scn.control.period_s
    z = {i: np.load(out / "swarm" / "logs" / f"agent-{i}.npz") for i in range(5)}
    recv_again, holds = {}, {}
    for i, s in logs.items():
        hold = [e["t"] for e in s["events"] if e["event"] == "mode" and e.get("reason") == "comms_silent"]
        assert hold and t_stop < hold[0] <= t_stop + 0.5 + 0.3, (hold, t_stop)
        holds[i] = hold[0]
        k = np.arange(len(z[i]["t"]))
        after = (k * T > t_stop + 0.3) & (z[i]["n_fresh"] > 0)
        recv_again[i] = float(k[after][0] * T)
        assert recv_again[i] - t_stop <= 5.5
        assert s["max_used_age_s"] <= s["options"]["avoid_keep_s"]
        assert not [e for e in s["events"] if e["event"] == "neighbour_forgotten"]
        if i != 0:
            assert s["rejected"].get("stale", 0) + s["rejected"].get("replay", 0) >= injected["n"] * 0.9
    _, recs = read_record(out / "swarm" / "record.encrec")
    hdr_t0 = read_record(out / "swarm" / "record.encrec")[0]["t0"]
    pub_again = {}
    for t, msg in iter_states(recs):
        if t - hdr_t0 > t_stop + 0.3 and msg.agent_id not in pub_again:
            pub_again[msg.agent_id] = t - hdr_t0
    assert set(pub_again) == set(range(5)) and max(pub_again.values()) - t_stop <= 5.5
    assert m["collisions"] == 0
    assert injected["n"] > 0
    print(
        f"\nbroker stop {t_stop:.2f} s / start {t_start:.2f} s: hold at {min(holds.values()):.2f}-{max(holds.values()):.2f} s; "
        f"receive again {min(recv_again.values()):.2f}-{max(recv_again.values()):.2f} s; ground station hears all again by "
        f"{max(pub_again.values()):.2f} s; {injected['n']} replayed states rejected"
    )


def test_secure_tls_commands(tmp_path):
    """TLS + credentials + ACL: heartbeats reach the agents (no failsafe), commands are acknowledged.
    No clear-text secret (a password, the TLS private key) is left anywhere under OUT/, and the private
    runtime folder that held them is gone."""
    scn = scenario(6.0)
    out = tmp_path / "tls"
    seen: dict = {}

    def capture(setup, t0):
        seen["passwords"] = list(setup.credentials.values())
        seen["secrets_dir"] = setup.secrets_dir
        seen["mode"] = setup.secrets_dir.stat().st_mode & 0o777
        key = (setup.secrets_dir / "server.key").read_text()
        seen["key"] = "".join(line for line in key.splitlines() if "-----" not in line)

    m = run_swarm(
        SwarmRun(
            scn,
            out,
            secure=True,
            tls=True,
            commands=["2:lock:all:target=0", "3:formation:group=0:name=circle,radius_m=3.5"],
            plots=False,
            on_start=capture,
        )
    )
    assert len(seen["passwords"]) == 6 and seen["mode"] == 0o700 and not seen["secrets_dir"].exists()
    assert not seen["secrets_dir"].is_relative_to(out)
    files = [p for p in out.rglob("*") if p.is_file()]
    assert (out / "swarm" / "broker" / "passwd").exists() and len(files) > 10
    for p in files:
        data = p.read_bytes()
        for secret in [*seen["passwords"], seen["key"][:40], "PRIVATE KEY"]:
            assert secret.encode() not in data, f"{p} holds a secret"
    cmds = m["swarm"]["ground_station"]["commands"]
    assert len(cmds) == 2 and all(c["latency_s"] is not None and len(c["acks"]) == 5 for c in cmds.values()), cmds
    for s in agent_logs(out).values():
        assert not any(e.get("reason") in ("comms_silent", "ground_station_silent") for e in s["events"])
    print(f"\nTLS command ack latencies: {[c['latency_s'] for c in cmds.values()]} s")
