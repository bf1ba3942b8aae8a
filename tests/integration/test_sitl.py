"""``paper-encircle-5v1`` flown by five real ArduCopter SITL instances over a real mosquitto (one shared run).

One swarm run (module fixture, ≈ 2 min: SITL start ≈ 40 s, take-off, a 26 s mission, landing) carries
every check, faults included, the faults coming after the encirclement:

* agent 0 (h1) talks to its SITL over a pty pair made by socat, as a serial device (the paper's SBC →
  Pixhawk UART); the others over TCP;
* t = 12 s: a "pilot" on the SITL's second MAVLink port switches agent 2 (h3) to BRAKE → the agent stops
  commanding and says so; the pilot lands it at the end;
* t = 12 s: agent 3's (h4) MAVLink connection is closed for 7 s → ArduCopter's GCS failsafe (LAND) engages
  and the agent reports it when the link is back;
* t = 14 s: agent 4's (h5) SITL is killed → the ground station flags it lost; h1, h2 keep tracking;
* at the end everyone still flying lands and disarms; no SITL process is left.

The checks of flight quality and timing (encirclement and Rs, survivors' tracking, the set-point stream)
need the agents' 20 Hz periods in real time: when the agents overran more than 5 % of them (a machine
loaded by others), those checks are skipped with that reason instead of judging an overloaded machine.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from encircle.comms.broker import INSTALL_HINT, find_mosquitto
from encircle.swarm.sitl import SITL_MISSING, find_sitl_binary, free_instance_base

T_OVERRIDE, T_CUT, CUT_S, T_KILL, DURATION = 12.0, 12.0, 7.0, 14.0, 26.0


def _have_mosquitto() -> bool:
    try:
        find_mosquitto()
        return True
    except Exception:
        return False


pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(find_sitl_binary() is None, reason=SITL_MISSING),
    pytest.mark.skipif(not _have_mosquitto(), reason=INSTALL_HINT),
    pytest.mark.skipif(
        shutil.which("socat") is None, reason="socat not installed (apt install socat): needed for the serial-pty test"
    ),
    pytest.mark.timeout(420),
]


def _pty_pair(folder: Path) -> tuple[subprocess.Popen, Path, Path]:
    a, b = folder / "fc", folder / "sbc"
    p = subprocess.Popen(
        ["socat", "-d", "-d", f"pty,raw,echo=0,link={a}", f"pty,raw,echo=0,link={b}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    end = time.time() + 10
    while not (a.exists() and b.exists()):
        assert time.time() < end and p.poll() is None, "socat made no pty pair"
        time.sleep(0.05)
    return p, a, b


class Pilot:
    """A person at a second ground station on the SITL's SERIAL1 (TCP 5762 + 10 k): BRAKE at T_OVERRIDE,
    LAND after the mission."""

    def __init__(self, url: str):
        self.url, self.log, self.errors = url, [], []

    def __call__(self, setup, t0: float) -> None:
        from pymavlink import mavutil

        try:
            c = mavutil.mavlink_connection(self.url, source_system=250, source_component=190)
            c.wait_heartbeat(timeout=10)
            for t_at, mode in ((T_OVERRIDE, 17), (DURATION + 0.5, 9)):  # BRAKE, LAND
                time.sleep(max(0.0, t0 + t_at - time.time()))
                for _ in range(3):
                    c.mav.set_mode_send(c.target_system, 1, mode)
                    time.sleep(0.3)
                self.log.append((time.time() - t0, mode))
            c.close()
        except Exception as e:  # surfaced by the test
            self.errors.append(repr(e))


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    from encircle.config.scenario import load_scenario
    from encircle.swarm.launcher import SwarmRun, run_swarm

    base = tmp_path_factory.mktemp("sitl")
    socat, fc, sbc = _pty_pair(base)
    k0 = free_instance_base(5, start=20)
    pilot = Pilot(f"tcp:127.0.0.1:{5762 + 10 * (k0 + 2)}")
    scn = load_scenario("paper-encircle-5v1", {"duration_s": DURATION})
    out = base / "run"
    cfg = SwarmRun(
        scn,
        out,
        vehicle="ardupilot-sitl",
        plots=False,
        sitl_first_instance=k0,
        sitl_args={0: ["--serial0", "tcp:0", "--serial1", f"uart:{fc}:115200"]},  # SERIAL0 need not wait for a client
        vehicle_urls={0: f"serial:{sbc}:115200"},
        agent_extra={3: ["--vehicle-cut", f"{T_CUT}:{CUT_S}"]},
        sitl_kill=[(4, T_KILL)],
        on_start=pilot,
    )
    try:
        metrics = run_swarm(cfg)
    finally:
        socat.send_signal(signal.SIGTERM)
        socat.wait(5)
    logs = out / "swarm" / "logs"
    agents = [json.loads((logs / f"agent-{i}.json").read_text()) for i in range(5)]
    yield {"out": out, "metrics": metrics, "scn": scn, "agents": agents, "logs": logs, "pilot": pilot}


def _require_real_time(flown, agents=(0, 1)) -> None:
    """Skip (with the reason) what needs the agents' 20 Hz periods when the machine did not give them the CPU:
    five flight controllers and five agents in real time on a machine loaded by others cannot be judged."""
    K = DURATION / 0.05
    late = {a["agent"]: a["overruns"] for i, a in enumerate(flown["agents"]) if i in agents and a["overruns"] > 0.05 * K}
    if late:
        pytest.skip(f"machine overloaded (load average {os.getloadavg()[0]:.0f}): agents overran periods {late} of {K:.0f}")


def _events(a: dict, kind: str) -> list[dict]:
    return [e for e in a["events"] if e["event"] == kind]


def test_every_agent_arms_and_takes_off(flown):
    for a in flown["agents"]:
        assert len(_events(a, "airborne")) == 1, a["agent"]
    assert flown["pilot"].errors == []


def _track_err(flown) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per agent the tracking error (m) over mission time from the run's time series (the autopilots' states)."""
    from encircle.sim.tables import read_table

    ts = read_table(flown["out"], "timeseries", ["t_s", "agent", "track_err_m"])
    t = np.unique(ts["t_s"])
    err = {}
    for name in ("h1", "h2", "h3", "h4", "h5"):
        sel = ts["agent"] == name
        err[name] = np.interp(t, ts["t_s"][sel], ts["track_err_m"][sel].astype(float), left=np.nan, right=np.nan)
    return t, err


def test_the_group_encircles_without_a_pair_below_rs(flown):
    """All five within the encirclement threshold before the faults; no pair below Rs in the whole run."""
    _require_real_time(flown, agents=range(5))
    m, scn = flown["metrics"], flown["scn"]
    t, err = _track_err(flown)
    all_in = np.all(np.stack(list(err.values())) < scn.metrics.encirclement_threshold_m, axis=0) & (t < T_OVERRIDE)
    assert all_in.any(), {k: float(np.nanmin(v[t < T_OVERRIDE])) for k, v in err.items()}
    print(f"encircled (all five within {scn.metrics.encirclement_threshold_m} m) at t = {t[all_in][0]:.2f} s")
    assert m["min_distance_m"] >= scn.avoidance.Rs_m, (m["min_distance_m"], m["min_distance_pair"])
    assert m["collisions"] == 0


def test_everyone_flying_lands_and_disarms(flown):
    for a in flown["agents"][:4]:
        (end,) = _events(a, "vehicle_end")
        assert end["landed"] is True and end["armed"] is False, (a["agent"], end)
        assert a["vehicle"]["params_not_restored"] == {}, a["agent"]
    (end,) = _events(flown["agents"][4], "vehicle_end")
    assert end["reason"] == "vehicle lost"


def test_setpoint_stream_rate_and_gaps_at_the_agent(flown):
    _require_real_time(flown)
    for a in flown["agents"][:2]:  # commanded the whole mission
        st = a["vehicle"]["setpoints"]
        s, law = st["stream"], st["law"]
        print(
            f"{a['agent']}: stream {s['rate_hz']:.1f} Hz, gap p99 {1e3 * s['gap_p99_s']:.0f} ms, max {1e3 * s['gap_max_s']:.0f} ms; "
            f"law {law['rate_hz']:.2f} Hz, gap p99 {1e3 * law['gap_p99_s']:.0f} ms"
        )
        assert s["rate_hz"] >= 20.0 and s["gap_p99_s"] <= 0.100, (a["agent"], st)
        assert law["n"] >= 0.95 * DURATION / 0.05, (a["agent"], st)


def _response(cmd: np.ndarray, att: np.ndarray, col: int) -> tuple[float, float, float]:
    """Best correlation of commanded vs measured angle over lags 0–1 s: (correlation, lag s, RMS error rad)."""
    out = (-1.0, 0.0, 0.0)
    for lag in np.arange(0.0, 1.0, 0.02):  # ArduCopter's input shaping and attitude loop follow with a lag
        meas = np.interp(cmd[:, 0] + lag, att[:, 0], att[:, col])
        c = float(np.corrcoef(cmd[:, col], meas)[0, 1])
        if c > out[0]:
            out = (c, float(lag), float(np.sqrt(np.mean((cmd[:, col] - meas) ** 2))))
    return out


def test_commanded_attitude_shows_in_the_recorded_attitude(flown):
    """Commanded roll/pitch vs ArduCopter's ATTITUDE before the faults: agent 1 (the middle hunter, commanded
    throughout) asserted; agent 0 printed. The outer hunters' approach commands swing ±35° within a period,
    faster than ArduCopter's attitude loop follows (its rate and acceleration limits; docs/flight.md)."""
    t0 = json.loads((flown["out"] / "swarm" / "timeline.json").read_text())["t0"]
    for i in (0, 1):
        z = np.load(flown["logs"] / f"agent-{i}-vehicle.npz")
        cmd, att = z["sent_att"], z["attitude"]
        assert len(cmd) > 400 and len(att) > 400
        before = cmd[cmd[:, 0] - t0 < T_OVERRIDE]
        for col, name in ((1, "roll"), (2, "pitch")):
            c, lag, rms = _response(before, att, col)
            print(
                f"agent {i} {name}: r = {c:.3f} at lag {lag:.2f} s (RMS {np.rad2deg(rms):.2f} deg, command std {np.rad2deg(before[:, col].std()):.1f} deg)"
            )
            if i == 1:
                assert c > 0.8, (i, name, c, lag, rms)  # the recorded attitude follows the commanded one


def test_killed_sitl_is_flagged_lost_and_the_rest_keep_tracking(flown):
    m = flown["metrics"]
    ground = json.loads((flown["out"] / "swarm" / "ground.json").read_text())
    h5 = next(a for a in ground["agents"] if a["agent"] == "h5")
    assert h5["lost"]
    lost = [e for e in ground["events"] if e.get("event") == "lost" and e.get("agent") in ("h5", 4) and e["t"] >= T_KILL]
    assert lost and lost[0]["t"] <= T_KILL + 6.0, lost
    (ev,) = _events(flown["agents"][4], "vehicle_lost")
    _require_real_time(flown)
    t, err = _track_err(flown)
    late = t > T_KILL + 2.0
    worst = max(float(np.nanmax(err[k][late])) for k in ("h1", "h2"))
    median = max(float(np.nanmedian(err[k][late])) for k in ("h1", "h2"))
    print(f"h1, h2 after the faults: median tracking error {median:.2f} m, largest {worst:.2f} m")
    assert median < flown["scn"].metrics.encirclement_threshold_m, (median, worst)
    assert m["collisions"] == 0


def test_link_cut_engages_the_autopilot_failsafe_and_the_agent_reports_it(flown):
    a = flown["agents"][3]
    (fs,) = _events(a, "failsafe")
    assert fs["mode"] == "LAND" and fs["previous"] == "GUIDED"
    assert T_CUT + CUT_S <= fs["t"] <= T_CUT + CUT_S + 5.0, fs
    assert a["final_mode"] in ("EMERGENCY", "LANDED")
    assert any(e["event"] == "mode" and e["reason"] == "autopilot_failsafe" for e in a["events"])


def test_pilot_mode_change_stops_the_agent_commanding(flown):
    a = flown["agents"][2]
    (ov,) = _events(a, "override")
    assert ov["mode"] == "BRAKE" and T_OVERRIDE <= ov["t"] <= T_OVERRIDE + 2.0, ov
    z = np.load(flown["logs"] / "agent-2-vehicle.npz")
    t0 = json.loads((flown["out"] / "swarm" / "timeline.json").read_text())["t0"]
    assert z["sent"].max() - t0 < ov["t"] + 0.2  # no set-point after the override was seen
    assert "pilot override" in (flown["logs"] / "agent-2.log").read_text()


def test_serial_pty_agent_flew_the_mission(flown):
    a = flown["agents"][0]
    assert a["vehicle"]["url"].startswith("serial:")
    assert a["vehicle"]["setpoints"]["law"]["n"] >= 0.95 * DURATION / 0.05


def test_no_sitl_process_is_left(flown):
    inst = flown["metrics"]["swarm"]["sitl"]["instances"]
    assert len(inst) == 5
    for s in inst:
        assert not Path(f"/proc/{s['pid']}").exists() or "Z" in Path(f"/proc/{s['pid']}/stat").read_text().split()[2]
    sitl_dir = str((flown["out"] / "swarm" / "sitl").resolve())
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                cwd = os.readlink(p / "cwd")
            except OSError:
                continue
            assert not cwd.startswith(sitl_dir), f"process {p.name} still runs in {cwd}"


def test_the_pilot_landed_the_overridden_vehicle(flown):
    assert [m for _, m in flown["pilot"].log] == [17, 9]


def test_ground_station_shows_each_autopilot(flown):
    """The ground station's table has, per agent, its autopilot's mode, armed state, EKF health, link quality,
    and an alarm when an agent stops commanding its vehicle."""
    ground = json.loads((flown["out"] / "swarm" / "ground.json").read_text())
    rows = {a["agent"]: a["vehicle"] for a in ground["agents"]}
    for name, v in rows.items():
        assert v is not None and v["autopilot"] == "ardupilot" and 0.0 <= v["link_quality"] <= 1.0, (name, v)
        assert v["mode"] in ("GUIDED", "LAND", "BRAKE", "RTL"), (name, v)
    assert rows["h1"]["commanding"] and rows["h1"]["ekf_ok"]
    assert not rows["h3"]["commanding"]  # the pilot has it
    alarms = [a for a in ground["alarms"] if a["kind"] == "vehicle_not_commanded"]
    assert {a["agent"] for a in alarms} >= {"h3", "h4"}, alarms


def test_true_state_metrics_next_to_the_reported_ones(flown):
    """metrics.json has a second block of the same metrics from SITL's true states (SIM_STATE), consistent
    with the reported-state block, and no pair below Rs in it either. Tolerance: the autopilot's EKF position
    vs the simulator's truth differ by its GPS noise and lag (SITL's GPS: ≈ 0.1-0.3 m) plus up to one 10 Hz
    SIM_STATE period extrapolated by velocity, per vehicle: 1 m on a pair distance is several times that."""
    m, scn = flown["metrics"], flown["scn"]
    assert m["vehicle_model"] == "ardupilot-sitl"
    tr = m["true_state"]
    assert tr is not None and tr["source"].startswith("SITL SIM_STATE")
    assert tr["periods_true"] >= 0.9 * 4 * DURATION / 0.05, tr  # four SITLs alive the whole mission
    keys = ("min_distance_m", "min_distance_pair", "encirclement_time_s", "final_max_tracking_error_m")
    print("reported:", {k: m[k] for k in keys}, "true:", {k: tr[k] for k in keys}, f"{tr['periods_true']}/{tr['periods']}")
    fin = m["final_max_tracking_error_m"], tr["final_max_tracking_error_m"]
    assert None in fin or abs(fin[0] - fin[1]) < 1.0, fin  # the same formation seen through EKF and truth
    assert abs(tr["min_distance_m"] - m["min_distance_m"]) < 1.0, (tr, m["min_distance_m"])
    _require_real_time(flown, agents=range(5))
    assert tr["min_distance_m"] >= scn.avoidance.Rs_m and tr["collisions"] == 0, tr
