"""Session takeover and reconnect storms against a real mosquitto (issue 13, item 5).

mosquitto 2.0.11 sends no DISCONNECT 0x8E when a second client connects with a client id in use: it
closes the first connection (its log: "Client agent-2 already connected, closing old connection.") and
publishes that connection's last will. The ground station sees the will of an agent that was talking a
moment before and is heard again at once, and raises ``session_takeover``; the two clients' backoff
(``MqttClient``: from the second short connection in a row, 0.5 s doubling to 30 s) ends the storm.

Five real ``Agent`` objects (threads, each with its own MQTT connection and last will, as ``encircle
agent`` makes them) fly ``paper-encircle-5v1`` (point mass) against a ``--secure`` broker; the ground
station runs with its live page, watched in Debian's chromium through Playwright when it is installed.
"""

from __future__ import annotations

import io
import os
import threading
import time

import pytest

from encircle.comms.broker import (
    GROUND_STATION_USER,
    INSTALL_HINT,
    AgentSpec,
    MosquittoBroker,
    MosquittoNotFound,
    Role,
    agent_username,
    find_mosquitto,
    generate_swarm_config,
    private_runtime_dir,
)
from encircle.comms.messages import LinkStatus, Mode, StatusMessage, encode
from encircle.comms.mqtt_client import MqttClient
from encircle.comms.topics import status_topic
from encircle.comms.transport import MqttTransport
from encircle.config.scenario import load_scenario
from encircle.swarm.agent import Agent
from encircle.swarm.ground import GroundStation

CHROMIUM = "/usr/bin/chromium"


def _have_mosquitto() -> bool:
    try:
        find_mosquitto()
        return True
    except MosquittoNotFound:
        return False


def _have_playwright() -> bool:
    try:
        import playwright.sync_api  # noqa: F401

        return os.path.exists(CHROMIUM)
    except ImportError:
        return False


pytestmark = [pytest.mark.broker, pytest.mark.skipif(not _have_mosquitto(), reason=INSTALL_HINT)]


def _storm(seconds: float, **kw) -> tuple[int, int, bool, list[str]]:
    """Two of our clients with one client id for ``seconds``: (connections lost, takeovers in the broker
    log, storm flagged, link event kinds)."""
    with MosquittoBroker() as broker:
        a = MqttClient("same", broker.host, broker.port, **kw)
        b = MqttClient("same", broker.host, broker.port, **kw)
        a.start()
        assert a.wait_connected(5)
        b.start()
        time.sleep(seconds)
        lost, storm = a.lost + b.lost, a.storm or b.storm
        a.stop()
        b.stop()
        taken = broker.log_tail(50000).count("already connected, closing old connection")
    return lost, taken, storm, [e[1] for e in list(a.link_events) + list(b.link_events)]


@pytest.mark.timeout(60)
def test_two_clients_with_one_id_back_off():
    """Two clients with the same client id kick each other off every ~0.1-0.2 s without the storm
    backoff (measured here, the control); with it the storm is flagged and slows to a few takeovers."""
    lost_no, taken_no, _, _ = _storm(5.0, storm_backoff_s=0.1, storm_max_backoff_s=0.1)
    lost, taken, storm, events = _storm(5.0)
    assert storm and "lost" in events and "connected" in events
    assert abs(taken - lost) <= 2 and abs(taken_no - lost_no) <= 2, (taken, lost, taken_no, lost_no)
    assert lost >= 3 and lost * 2 < lost_no, (lost, lost_no)
    print(
        f"\ntwo clients, one id, 5 s: {lost} takeovers with the storm backoff, {lost_no} without (broker log: {taken} / {taken_no})"
    )


def _will(index: int) -> tuple:
    msg = StatusMessage(index, 0xFFFFFFFF, time.time(), LinkStatus.OFFLINE, Mode.EMERGENCY)
    return status_topic("encircle", index), encode(msg), 1, True, 60


@pytest.mark.timeout(120)
def test_takeover_raises_an_alarm_within_1_s(tmp_path):
    scn = load_scenario("paper-encircle-5v1", {"duration_s": 9.0, "vehicle.model": "point_mass"})
    secrets = private_runtime_dir()
    specs = [AgentSpec(i, Role.HUNTER, 0) for i in range(5)]
    setup = generate_swarm_config(tmp_path / "broker", "encircle", specs, secrets_dir=secrets)
    alarm_log = io.StringIO()
    browser_ctx = None
    with MosquittoBroker(setup) as broker:
        cred = setup.credentials
        agents, transports = [], []
        for i in range(5):
            u = agent_username(i)
            tr = MqttTransport(u, broker.host, broker.port, username=u, password=cred[u], will=_will(i))
            agents.append(Agent(scn, i, tr))
            transports.append(tr.start())
        gtr = MqttTransport(
            GROUND_STATION_USER, broker.host, broker.port, username=GROUND_STATION_USER, password=cred[GROUND_STATION_USER]
        )
        gs = GroundStation(scn, gtr, alarm_stream=alarm_log)
        gtr.start()
        assert all(t.wait_connected(10) for t in [*transports, gtr])
        from encircle.web.live import LiveWeb
        from encircle.web.server import WebServer

        server = WebServer("127.0.0.1", _free_port()).start()
        live = LiveWeb(gs, server)
        page = None
        if _have_playwright():
            from playwright.sync_api import sync_playwright

            browser_ctx = sync_playwright().start()
            browser = browser_ctx.chromium.launch(
                executable_path=CHROMIUM, headless=True, args=["--no-sandbox", "--disable-gpu", "--no-first-run"]
            )
            page = browser.new_page()
            page.goto(server.url)
        time.sleep(0.5)  # SUBACKs
        t0 = time.time() + 0.5
        gs.start(t0)
        for a in agents:
            a.start(t0)
        stop = threading.Event()
        threads = [threading.Thread(target=a.run_free, kwargs={"stop": stop.is_set}, daemon=True) for a in agents]
        threads.append(
            threading.Thread(
                target=gs.run, args=(t0 + scn.duration_s,), kwargs={"stop": stop.is_set, "hook": live.tick}, daemon=True
            )
        )
        for th in threads:
            th.start()
        try:
            time.sleep(max(0.0, t0 + 4.0 - time.time()))
            # an insider with agent 2's credentials connects once: mosquitto closes agent 2's session
            intruder = MqttClient(
                agent_username(2), broker.host, broker.port, username=agent_username(2), password=cred["agent-2"]
            )
            intruder.paho.reconnect_delay_set(60, 60)  # connects once, does not fight back
            t_take = time.time()
            intruder.start()
            assert intruder.wait_connected(5)
            t_conn = time.time()
            deadline = t_conn + 3.0
            while time.time() < deadline and not any(a["kind"] == "session_takeover" for a in gs.alarms):
                time.sleep(0.005)
            alarm = next(a for a in gs.alarms if a["kind"] == "session_takeover")
            t_page = None
            if page is not None:
                page.wait_for_function(
                    "() => { const s = window.__encircle_state; return s && s.alarms.some(a => a.kind === 'session_takeover'); }",
                    timeout=3000,
                    polling=10,
                )
                t_page = time.time()
                banner = page.inner_text("#alarms")
                assert "session takeover" in banner and "h3" in banner and page.is_visible("#alarms")
            intruder.stop()
        finally:
            stop.set()
            for th in threads:
                th.join(5)
            if browser_ctx is not None:
                browser_ctx.stop()
            server.close()
            for t in [*transports, gtr]:
                t.close()
    import shutil

    shutil.rmtree(secrets, ignore_errors=True)
    assert alarm["agent"] == "h3" and alarm["id"] == 2
    latency = alarm["wall"] - t_take
    assert latency <= 1.0, latency
    if t_page is not None:
        assert t_page - t_take <= 1.0, t_page - t_take
    assert f"ALARM session_takeover {alarm['agent']}" in alarm_log.getvalue()
    after = [e["event"] for e in gs.events if e.get("id") == 2 and e["wall"] >= t_take and e["event"] in ("back", "will")]
    assert after[:2] == ["will", "back"], after
    print(
        f"\ntakeover of agent 2 at +{t_take - t0:.2f} s (intruder connected after {t_conn - t_take:.3f} s): alarm after "
        f"{latency:.3f} s" + ("" if t_page is None else f", on the page after {t_page - t_take:.3f} s")
    )


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
