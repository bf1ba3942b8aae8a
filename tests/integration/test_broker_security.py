"""Security and fault behaviour against a real mosquitto broker (started and killed by the tests).

Observed with Debian's mosquitto 2.0.11 (MQTT v5 clients):
* no credentials / unknown user / wrong password: CONNACK 0x87 Not authorized (not 0x86);
* publish denied by the ACL at QoS 1: PUBACK 0x87 Not authorized, message delivered to nobody, client
  stays connected;
* subscribe to a filter the ACL does not allow: SUBACK grants it, but messages the client may not read are
  not delivered (checked per message at delivery).
"""

from __future__ import annotations

import os
import threading
import time

import pytest

from encircle.comms import (
    AckMessage,
    AckStatus,
    AddressKind,
    CommandKind,
    CommandMessage,
    MessageValidator,
    Mode,
    StateMessage,
    TargetEstimateMessage,
    command_topic,
    encode,
    state_topic,
    subscriptions,
    target_topic,
)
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
)
from encircle.comms.mqtt_client import MqttClient


def _have_mosquitto() -> bool:
    try:
        find_mosquitto()
        return True
    except MosquittoNotFound:
        return False


def broker_test(fn):
    """Mark a test as needing the mosquitto binary; skip it with the install hint where it is missing."""
    fn = pytest.mark.skipif(not _have_mosquitto(), reason=INSTALL_HINT)(fn)
    return pytest.mark.broker(pytest.mark.timeout(30)(fn))


SWARM = "sec"
NOT_AUTHORIZED = 0x87
AGENTS = [AgentSpec(1, Role.HUNTER, 0), AgentSpec(2, Role.HUNTER, 0), AgentSpec(3, Role.RECON)]


class Inbox:
    def __init__(self):
        self.items: list[tuple[str, bytes]] = []
        self.cond = threading.Condition()

    def __call__(self, topic: str, payload: bytes) -> None:
        with self.cond:
            self.items.append((topic, payload))
            self.cond.notify_all()

    def wait_for(self, pred, timeout: float = 3.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: any(pred(t, p) for t, p in self.items), timeout)

    def topics(self) -> set[str]:
        with self.cond:
            return {t for t, _ in self.items}

    def payloads(self, topic: str) -> list[bytes]:
        with self.cond:
            return [p for t, p in self.items if t == topic]


def client(broker, setup, agent_id, inbox=None, group=None, subscribe=True) -> MqttClient:
    user = GROUND_STATION_USER if agent_id is None else agent_username(agent_id)
    c = MqttClient(
        user, broker.host, broker.port, username=user, password=setup.credentials[user], ca_cert=setup.ca_cert, on_message=inbox
    )
    if subscribe:
        for f in subscriptions(SWARM, agent_id, group):
            c.subscribe(f, qos=1)
    c.start()
    assert c.wait_connected(5), f"{user} did not connect"
    return c


def state(agent_id, seq, **kw):
    return StateMessage(agent_id, seq, time.time(), 31.0, 121.0, 15.0, 1.0, 0.5, 0.0, Mode.FORMATION, **kw)


def wait_subscribed(pub: MqttClient, inbox: Inbox, topic: str) -> None:
    """Publish probes until the subscriber gets one (its SUBSCRIBE is processed asynchronously)."""
    for i in range(100):
        pub.publish(topic, encode(state(int(topic.rsplit("/", 1)[1]), i)), qos=1)
        if inbox.wait_for(lambda t, p: t == topic, 0.05):
            return
    raise AssertionError(f"subscription never delivered {topic}")


@pytest.fixture(scope="module")
def secure_broker(tmp_path_factory):
    setup = generate_swarm_config(tmp_path_factory.mktemp("broker"), SWARM, AGENTS)
    with MosquittoBroker(setup) as broker:
        yield broker, setup


@broker_test
def test_config_files(secure_broker):
    broker, setup = secure_broker
    conf = setup.conf_path.read_text()
    for line in (
        "allow_anonymous false",
        "set_tcp_nodelay true",
        "use_username_as_clientid true",
        f"listener {broker.port} 127.0.0.1",
    ):
        assert line in conf
    passwd = setup.passwd_path.read_text()
    assert all(pw not in passwd for pw in setup.credentials.values())
    assert all(line.split(":", 1)[1].startswith("$7$") for line in passwd.splitlines())
    assert oct(os.stat(setup.passwd_path).st_mode & 0o777) == "0o600"


@pytest.mark.parametrize("username, password", [(None, None), ("agent-1", "wrong"), ("intruder", "x"), (GROUND_STATION_USER, "")])
@broker_test
def test_bad_credentials_refused(secure_broker, username, password):
    broker, _ = secure_broker
    c = MqttClient("intruder", broker.host, broker.port, username=username, password=password)
    c.start()
    try:
        deadline = time.monotonic() + 3
        while c.last_connack is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert c.last_connack == NOT_AUTHORIZED
        assert not c.connected.is_set()
    finally:
        c.stop()


@broker_test
def test_valid_state_reaches_other_agent(secure_broker):
    broker, setup = secure_broker
    inbox_b = Inbox()
    a = client(broker, setup, 1, group=0)
    b = client(broker, setup, 2, inbox_b, group=0)
    try:
        topic = state_topic(SWARM, 1)
        wait_subscribed(a, inbox_b, topic)
        v = MessageValidator(SWARM)
        msg = state(1, 1000)
        a.publish(topic, encode(msg), qos=1)
        assert inbox_b.wait_for(lambda t, p: t == topic and p == encode(msg))
        # the probes before it count 0, 1, ...: seq 1000 right after them is a jump the validator refuses
        # (comms.validate, sequence window), so the delivered message is checked by a fresh validator
        results = [v.validate(topic, inbox_b.payloads(topic)[-1])]
        assert results[-1].ok and results[-1].message == msg
        assert a.failures() == 0
    finally:
        a.stop()
        b.stop()


@broker_test
def test_forged_state_and_agent_commands_reach_nobody(secure_broker):
    broker, setup = secure_broker
    inbox_b, inbox_gs = Inbox(), Inbox()
    a = client(broker, setup, 1, group=0)
    b = client(broker, setup, 2, inbox_b, group=0)
    gs = client(broker, setup, None, inbox_gs)
    try:
        own = state_topic(SWARM, 1)
        wait_subscribed(a, inbox_b, own)
        wait_subscribed(a, inbox_gs, own)
        forged = state_topic(SWARM, 2)
        cmd = CommandMessage(1, 0, time.time(), CommandKind.LAND, AddressKind.ALL)
        cmd_topics = [
            command_topic(SWARM),
            command_topic(SWARM, AddressKind.AGENT, 2),
            command_topic(SWARM, AddressKind.GROUP, 0),
        ]
        infos = [a.publish(forged, encode(state(2, 10**6)), qos=1)]
        infos += [a.publish(t, encode(cmd), qos=1) for t in cmd_topics]
        infos.append(a.publish(target_topic(SWARM, 1), b"hunters publish no target estimates", qos=1))
        for info in infos:
            info.wait_for_publish(3)
        assert a.publish_failures[forged][NOT_AUTHORIZED] == 1
        for t in cmd_topics:
            assert a.publish_failures[t][NOT_AUTHORIZED] == 1
        assert a.publish_failures[target_topic(SWARM, 1)][NOT_AUTHORIZED] == 1
        # a sentinel after the denied publishes: per-client ordering means anything delivered would be there
        sentinel = encode(state(1, 10**6))
        a.publish(own, sentinel, qos=1)
        assert inbox_b.wait_for(lambda t, p: p == sentinel)
        assert inbox_gs.wait_for(lambda t, p: p == sentinel)
        for inbox in (inbox_b, inbox_gs):
            assert not inbox.topics() & {forged, *cmd_topics, target_topic(SWARM, 1)}
        assert a.connected.is_set()  # denial does not disconnect
    finally:
        for c in (a, b, gs):
            c.stop()


@broker_test
def test_ground_station_commands_and_acks(secure_broker):
    broker, setup = secure_broker
    inbox_a, inbox_gs = Inbox(), Inbox()
    a = client(broker, setup, 1, inbox_a, group=0)
    gs = client(broker, setup, None, inbox_gs)
    r = client(broker, setup, 3)
    try:
        own = state_topic(SWARM, 1)
        wait_subscribed(a, inbox_gs, own)
        v = MessageValidator(SWARM, max_age_s=5.0)
        topic = command_topic(SWARM, AddressKind.GROUP, 0)
        cmd = CommandMessage(77, 0, time.time(), CommandKind.LOCK, AddressKind.GROUP, 0, target_id=2)
        for _ in range(100):  # a's subscriptions may still be in flight
            gs.publish(topic, encode(cmd), qos=1)
            if inbox_a.wait_for(lambda t, p: t == topic, 0.05):
                break
        assert v.validate(topic, inbox_a.payloads(topic)[0]).message == cmd
        ack = AckMessage(1, 77, AckStatus.ACCEPTED, 0, time.time())
        a.publish(f"encircle/{SWARM}/ack/1", encode(ack), qos=1)
        assert inbox_gs.wait_for(lambda t, p: t == f"encircle/{SWARM}/ack/1")
        # the recon agent may publish target estimates; the ground station gets them
        est = TargetEstimateMessage(3, 2, 0, time.time(), (1.0, 2.0, 0.0), (0.5, 0.0, 0.0))
        info = r.publish(target_topic(SWARM, 3), encode(est), qos=1)
        info.wait_for_publish(3)
        assert r.failures() == 0
        assert inbox_gs.wait_for(lambda t, p: t == target_topic(SWARM, 3))
        assert gs.failures() == 0
    finally:
        for c in (a, gs, r):
            c.stop()


@broker_test
def test_subscribing_to_others_commands_gets_nothing(secure_broker):
    broker, setup = secure_broker
    spy_inbox, inbox_b = Inbox(), Inbox()
    spy = client(broker, setup, 1, spy_inbox, subscribe=False)
    b = client(broker, setup, 2, inbox_b, group=0)
    gs = client(broker, setup, None)
    try:
        spy.subscribe(command_topic(SWARM, AddressKind.AGENT, 2), qos=1)
        spy.subscribe(f"encircle/{SWARM}/#", qos=1)
        topic = command_topic(SWARM, AddressKind.AGENT, 2)
        cmd = CommandMessage(5, 0, time.time(), CommandKind.RETURN, AddressKind.AGENT, 2)
        for _ in range(100):
            gs.publish(topic, encode(cmd), qos=1)
            if inbox_b.wait_for(lambda t, p: t == topic, 0.05):
                break
        # spy also gets b's states via '#' (it may read states); use one as the ordering sentinel
        sentinel = encode(state(2, 10**7))
        for i in range(100):
            b.publish(state_topic(SWARM, 2), sentinel, qos=1)
            if spy_inbox.wait_for(lambda t, p: p == sentinel, 0.05):
                break
        assert spy_inbox.wait_for(lambda t, p: p == sentinel, 0.1)
        assert topic not in spy_inbox.topics()
    finally:
        for c in (spy, b, gs):
            c.stop()


@broker_test
def test_broker_restart_client_reconnects(tmp_path):
    setup = generate_swarm_config(tmp_path, SWARM, AGENTS)
    with MosquittoBroker(setup) as broker:
        inbox_b = Inbox()
        a = client(broker, setup, 1, group=0)
        b = client(broker, setup, 2, inbox_b, group=0)
        try:
            topic = state_topic(SWARM, 1)
            wait_subscribed(a, inbox_b, topic)
            port, pid = broker.port, broker.pid
            broker.stop()
            assert broker.pid is None
            time.sleep(0.5)  # broker down for a while: clients back off
            broker.start()
            t0 = time.monotonic()
            assert broker.port == port and broker.pid != pid
            assert a.wait_connected(2.5) and b.wait_connected(2.5)
            reconnect_s = time.monotonic() - t0
            # b re-subscribed (the broker kept no session): a's new state reaches it
            msg = encode(state(1, 10**8))
            for _ in range(100):
                a.publish(topic, msg, qos=1)
                if inbox_b.wait_for(lambda t, p: p == msg, 0.05):
                    break
            assert inbox_b.wait_for(lambda t, p: p == msg, 0.1)
            assert b.resubscribes >= 1
            print(f"reconnected {reconnect_s:.3f} s after the broker came back")
            assert reconnect_s < 2.5
            # a crash (SIGKILL) too
            broker.kill()
            broker.start()
            assert a.wait_connected(2.5)
        finally:
            a.stop()
            b.stop()
    assert not broker.running


@broker_test
def test_no_orphan_process(tmp_path):
    broker = MosquittoBroker()
    broker.start()
    pid = broker.pid
    os.kill(pid, 0)
    broker.close()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # reaped (wait() was called), so the pid is gone


@broker_test
def test_tls_listener(tmp_path):
    setup = generate_swarm_config(tmp_path, SWARM, AGENTS, tls=True)
    assert setup.ca_cert is not None and setup.ca_cert.exists()
    with MosquittoBroker(setup) as broker:
        inbox = Inbox()
        a = client(broker, setup, 1, group=0)
        b = client(broker, setup, 2, inbox, group=0)
        try:
            wait_subscribed(a, inbox, state_topic(SWARM, 1))
        finally:
            a.stop()
            b.stop()
        plain = MqttClient("p", broker.host, broker.port, username="agent-1", password=setup.password(1))
        plain.start()
        try:
            assert not plain.wait_connected(0.5)  # plain TCP to a TLS listener
        finally:
            plain.stop()


@broker_test
def test_hashlib_password_file_is_accepted(tmp_path):
    setup = generate_swarm_config(tmp_path, SWARM, AGENTS, use_mosquitto_passwd=False)
    assert setup.hasher == "hashlib"
    with MosquittoBroker(setup) as broker:
        c = client(broker, setup, 3)
        c.stop()


def test_missing_mosquitto_message(monkeypatch):
    import encircle.comms.broker as br

    monkeypatch.setattr(br.shutil, "which", lambda name: None)
    monkeypatch.setattr(br.os, "access", lambda *a: False)
    with pytest.raises(MosquittoNotFound, match="apt-get install mosquitto"):
        MosquittoBroker()


@broker_test
def test_killed_transport_sends_its_last_will():
    """MqttTransport.kill drops the connection without DISCONNECT: the broker publishes the will (what the
    swarm sees when an agent process dies); close() is a clean disconnect and sends none."""
    from encircle.comms.transport import MqttTransport

    with MosquittoBroker() as broker:
        watcher = MqttTransport("watcher", broker.host, broker.port).start()
        assert watcher.wait_connected(5.0)
        watcher.subscribe("will/#", qos=1)
        dying = [
            MqttTransport(f"a{k}", broker.host, broker.port, will=(f"will/a{k}", b"gone", 1, False, None)).start()
            for k in range(2)
        ]
        assert all(d.wait_connected(5.0) for d in dying)
        time.sleep(0.3)
        dying[0].close()
        dying[1].kill()
        got, end = [], time.time() + 5.0
        while time.time() < end and not got:
            watcher.wait(0.2)
            got += [topic for _, topic, _ in watcher.poll()]
        time.sleep(0.5)
        got += [topic for _, topic, _ in watcher.poll()]
        watcher.close()
    assert got == ["will/a1"]


@broker_test
def test_secrets_outside_the_config_folder_and_user_passwords(tmp_path):
    """With ``secrets_dir`` the config folder holds no clear-text secret (the passwords only hashed, no
    key); a password given by the user is the one the broker accepts."""
    from encircle.comms.broker import private_runtime_dir

    secrets_dir = private_runtime_dir()
    try:
        given = "a password the operator chose"
        setup = generate_swarm_config(
            tmp_path / "conf", SWARM, AGENTS, tls=True, secrets_dir=secrets_dir, credentials={agent_username(1): given}
        )
        assert setup.password(1) == given and setup.credentials_path == secrets_dir / "credentials.json"
        assert oct(secrets_dir.stat().st_mode & 0o777) == "0o700"
        assert {p.name for p in secrets_dir.iterdir()} == {"credentials.json", "server.key"}
        for p in (tmp_path / "conf").rglob("*"):
            data = p.read_bytes()
            assert b"PRIVATE KEY" not in data, p
            assert all(pw.encode() not in data for pw in setup.credentials.values()), p
        with MosquittoBroker(setup) as broker:
            c = client(broker, setup, 1, subscribe=False)
            c.stop()
    finally:
        import shutil

        shutil.rmtree(secrets_dir, ignore_errors=True)
