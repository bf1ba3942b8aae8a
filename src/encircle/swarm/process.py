"""An agent or the ground station as an operating-system process: broker URLs, credentials files, the
start signal the launcher writes, ready files, and ``agent_main`` (the ``encircle agent`` command)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from encircle.comms.messages import LinkStatus, Mode, StatusMessage, encode
from encircle.comms.topics import status_topic
from encircle.procs import CpuMeter, profile_path
from encircle.swarm.agent import Agent, AgentOptions


def parse_broker_url(url: str) -> tuple[str, int, bool]:
    """``mqtt://host:port`` / ``mqtts://host:port`` (TLS) / ``host:port`` -> (host, port, tls)."""
    tls = url.startswith("mqtts://")
    rest = url.split("://", 1)[1] if "://" in url else url
    host, _, port = rest.rpartition(":")
    if not host:
        host, port = rest, ("8883" if tls else "1883")
    return host, int(port), tls


def wait_start(start_file: str | None, t0: float | None, timeout_s: float = 120.0) -> float:
    """Mission start time: from ``t0``, or the JSON ``{"t0": ...}`` the launcher writes into ``start_file``."""
    if t0 is not None:
        return float(t0)
    if start_file is None:
        return time.time()
    p = Path(start_file)
    end = time.time() + timeout_s
    while not p.exists():
        if time.time() > end:
            raise TimeoutError(f"no start signal in {start_file} after {timeout_s} s")
        time.sleep(0.02)
    return float(json.loads(p.read_text())["t0"])


def touch(path: str | None) -> None:
    if path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(".tmp")
        tmp.write_text(str(time.time()))
        tmp.rename(p)


def load_credentials(path: str | None, user: str) -> str | None:
    if not path:
        return None
    creds = json.loads(Path(path).read_text())
    if user not in creds:
        raise KeyError(f"{path}: no credentials for {user!r}")
    return creds[user]


def connect_transport(user: str, broker: str, credentials: str | None, ca_cert: str | None, **kw):
    """An unstarted :class:`~encircle.comms.transport.MqttTransport` for broker user ``user`` at ``broker``
    (``mqtt://`` or ``mqtts://``), with its password from the ``credentials`` file when one is given and
    the CA certificate for TLS; ``kw`` goes to the transport (will, impairment). Returns (transport,
    password)."""
    from encircle.comms.transport import MqttTransport

    host, port, tls = parse_broker_url(broker)
    password = load_credentials(credentials, user)
    ca = ca_cert if (tls or ca_cert) else None
    return MqttTransport(user, host, port, username=user if password else None, password=password, ca_cert=ca, **kw), password


def _profiler(name: str):
    """``ENCIRCLE_PROFILE=DIR``: a running cProfile of this (main) thread, else None."""
    if profile_path(name) is None:
        return None
    import cProfile

    p = cProfile.Profile(time.thread_time)  # CPU time of this thread: the figures do not depend on the load
    p.enable()
    return p


def _dump_profile(prof, name: str) -> None:
    if prof is not None:
        prof.disable()
        path = profile_path(name)
        if path is not None:
            prof.dump_stats(path)


def stop_flag() -> dict:
    """``{"flag": False}``, set to True by SIGTERM (the launcher's way to stop a process cleanly)."""
    import signal

    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.__setitem__("flag", True))
    return stop


def agent_main(
    scenario: str,
    index: int,
    broker: str = "mqtt://127.0.0.1:1883",
    *,
    overrides: dict | None = None,
    credentials: str | None = None,
    ca_cert: str | None = None,
    start_file: str | None = None,
    t0: float | None = None,
    log_dir: str | None = None,
    ready_file: str | None = None,
    loss: float = 0.0,
    delay_s: float = 0.0,
    jitter_s: float = 0.0,
    fault_seed: int = 0,
    options: AgentOptions | None = None,
    vehicle: str = "sim",
    vehicle_cut: tuple[float, float] | None = None,
    land_timeout_s: float = 90.0,
    vehicle_kernel: str = "numba",
) -> int:
    """``encircle agent``: one agent over MQTT until the end of the scenario (or SIGTERM / Ctrl-C).

    ``vehicle``: ``sim`` (its own simulated vehicle) or a flight controller (``mavlink:URL``, ``px4:URL``,
    :func:`encircle.flight.link.parse_vehicle_spec`): then before the MQTT start the agent connects,
    checks health, sets parameters, arms and takes off to its start point (:func:`fly_prepare`); at the
    end of the mission it lands (autopilot LAND) and waits until disarmed, then restores the parameters.
    ``vehicle_cut`` = (T, D): fault injection, the MAVLink connection is closed at mission time T for D s.
    ``vehicle_kernel``: ``numba`` flies the own simulated rigid body on the compiled kernel
    (``vehicle.backend=numba``, :class:`~encircle.kernels.FastRigidBody`: the same model within 1e-9; the
    numpy model on one agent costs ~8 ms of CPU per 50 ms period, half of a hunter's budget), loaded
    before the agent reports ready; ``scenario``: the scenario's ``vehicle.backend``."""
    from encircle.comms.broker import agent_username
    from encircle.config.scenario import load_scenario
    from encircle.swarm.faults import LinkImpairment

    opt = options or AgentOptions()
    if vehicle_kernel not in ("numba", "scenario"):
        raise ValueError(f"vehicle kernel {vehicle_kernel!r}: numba | scenario")
    overrides = dict(overrides or {})
    if vehicle_kernel == "numba" and vehicle == "sim" and have_numba():
        overrides.setdefault("vehicle.backend", "numba")
    scn = load_scenario(scenario, overrides)
    imp = LinkImpairment(loss, delay_s, jitter_s, seed=fault_seed * 100_003 + index + 1)
    will_msg = StatusMessage(index, 0xFFFFFFFF, time.time(), LinkStatus.OFFLINE, Mode.EMERGENCY)
    will = (status_topic(opt.swarm, index), encode(will_msg), 1, True, opt.will_expiry_s)
    holder: list[Agent] = []

    def link_event(t: float, what: str, detail: str) -> None:  # paho's thread: connection lost / back
        if holder:
            holder[0]._event(f"link_{what}", detail=detail)

    tr, _ = connect_transport(
        agent_username(index),
        broker,
        credentials,
        ca_cert,
        will=will,
        impairment=imp if imp.active else None,
        on_link_event=link_event,
    )
    stop = stop_flag()
    link = make_vehicle_link(scn, index, vehicle, opt)
    agent = Agent(scn, index, tr, opt, vehicle=link)
    holder.append(agent)
    if link is None:
        warm_vehicle(scn)
    try:
        if link is not None:
            fly_prepare(agent, stop)
        tr.start()
        if not tr.wait_connected(30.0):
            raise ConnectionError(f"agent {index}: no connection to {broker} in 30 s")
        time.sleep(0.3)  # SUBACKs
        agent.publish_status(force=True)
        touch(ready_file)
        agent.start(wait_start(start_file, t0))
        if link is not None:
            agent.link.hand_over()
            if vehicle_cut is not None:
                _schedule_cut(agent, vehicle_cut)
        meter = CpuMeter()
        prof = _profiler(f"agent-{index}")
        try:
            if opt.lockstep:
                agent.run_lockstep(stop=lambda: stop["flag"])
            else:
                agent.run_free(stop=lambda: stop["flag"])
        except KeyboardInterrupt:
            pass
        finally:
            _dump_profile(prof, f"agent-{index}")
            agent.cpu = meter.report((agent.k + 1) * agent.T)
        agent._event("finished")
        if link is not None:
            fly_finish(agent, land_timeout_s)
        return 0
    finally:
        agent.stop_recon()
        if link is not None:
            agent.link.close()
        if log_dir:
            agent.save(log_dir)
        tr.close()


def have_numba() -> bool:
    """Whether numba is installed (the ``fast`` extra); without it the agents fly the numpy model."""
    import importlib.util

    return importlib.util.find_spec("numba") is not None


def warm_vehicle(scn) -> None:
    """A compiled vehicle model (``vehicle.backend=numba``) compiles, or loads from numba's on-disk cache,
    its kernel on its first step: do that now, on a throwaway model, not in the mission's first period
    (the launcher does it once before it starts the agents, so that they all load the cache)."""
    if scn.vehicle.backend != "numba" or scn.vehicle.model != "rigid_body":
        return
    from encircle.control.attitude import AttitudeSetpoint
    from encircle.dynamics.base import SwarmState
    from encircle.sim.mission import make_vehicle

    z = np.zeros(1)
    hover = np.full(1, 9.81 * scn.vehicle.mass_kg)
    sp = AttitudeSetpoint(roll=z, pitch=z, yaw=z, thrust=hover, accel=np.zeros((1, 3)), limited=np.zeros(1, np.int64))
    make_vehicle(scn).step(SwarmState.at_rest(np.array([[0.0, 0.0, -10.0]]), z), sp, scn.control.period_s)


def make_vehicle_link(scn, index: int, vehicle: str, opt: AgentOptions):
    """None for the simulated vehicle (the agent builds it), else the flight controller's MAVLink link."""
    from encircle.flight.link import parse_vehicle_spec

    kind, url = parse_vehicle_spec(vehicle)
    if kind == "sim" or url is None:
        return None
    from encircle.flight.mavlink import make_mavlink_link

    return make_mavlink_link(
        kind,
        url,
        opt.origin,
        name=f"agent {index}",
        command=scn.vehicle.mavlink_command,
        mass_kg=scn.vehicle.mass_kg,
        max_tilt_deg=scn.vehicle.max_tilt_deg,
        log=lambda s: print(s, flush=True),
    )


def fly_prepare(agent: Agent, stop: dict, connect_s: float = 60.0, ready_s: float = 180.0, takeoff_s: float = 60.0) -> None:
    """The flight procedure before the mission: heartbeat, health/pre-arm, parameters, mode, arm, take off to
    the agent's start point. Each step has a timeout and a clear error (``FlightError``)."""
    link, i, m = agent.link, agent.i, agent.m
    t0 = time.time()
    print(f"agent {i}: connecting to the flight controller", flush=True)
    link.connect(connect_s)
    print(f"agent {i}: heartbeat after {time.time() - t0:.1f} s; waiting for EKF, GPS and pre-arm checks", flush=True)
    link.prepare(ready_s)
    if stop["flag"]:
        raise KeyboardInterrupt
    print(f"agent {i}: ready to arm after {time.time() - t0:.1f} s; arming, taking off to {-m.start_pos[i, 2]:.1f} m", flush=True)
    link.takeoff(m.start_pos[i], float(m.yaw[i]), takeoff_s)
    agent._event("airborne", after_s=round(time.time() - t0, 1))
    print(f"agent {i}: airborne after {time.time() - t0:.1f} s", flush=True)


def fly_finish(agent: Agent, timeout_s: float) -> None:
    """End of the mission: LAND (unless a pilot or the autopilot has the vehicle) and wait until disarmed."""
    link, i = agent.link, agent.i
    if agent.vehicle_stale and link.status().state_age_s > agent.opt.vehicle_lost_s:
        agent._event("vehicle_end", landed=None, reason="vehicle lost")
        print(f"agent {i}: end of mission: the flight controller is lost (no state), nothing to land", flush=True)
        return
    if agent.commanding and agent.mode != Mode.LANDED:
        agent.set_mode(Mode.LANDING, "mission_end")
    elif not agent.commanding:
        print(
            f"agent {i}: end of mission: the vehicle is not the agent's (mode {link.status().mode}); waiting for it to land",
            flush=True,
        )
    ok = link.wait_landed(timeout_s) if hasattr(link, "wait_landed") else link.landed()
    st = link.status()
    agent._event("vehicle_end", landed=bool(ok), armed=st.armed, mode=st.mode)
    print(f"agent {i}: end of mission: {'landed and disarmed' if ok else 'NOT landed/disarmed'} (mode {st.mode})", flush=True)
    if ok and agent.mode != Mode.LANDED:
        agent.set_mode(Mode.LANDED, "touchdown")
        agent.publish_status(force=True)


def _schedule_cut(agent: Agent, cut: tuple[float, float]) -> None:
    import threading

    t_cut, dur = cut
    t0 = agent._start_time()

    from encircle.flight.mavlink import MavlinkLink

    link = agent.link
    if not isinstance(link, MavlinkLink):
        raise ValueError("--vehicle-cut needs a MAVLink vehicle")

    def run() -> None:
        time.sleep(max(0.0, t0 + t_cut - time.time()))
        link.cut()
        time.sleep(dur)
        link.restore()

    threading.Thread(target=run, daemon=True).start()
