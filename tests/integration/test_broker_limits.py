"""Resource limits against a real mosquitto (2.0.11 here): one oversized publish or many large ones must
not stall the swarm (issue 13, item 1).

Observed with the generated config (``max_packet_size`` 3072): mosquitto closes the connection of a
client whose PUBLISH announces more than the limit as soon as it has read the packet's length (log:
"Client ... disconnected due to oversize packet" is not printed by 2.0.11 at notice level; the client
just sees its socket closed), so its peak memory stays at a few MB instead of the 608 MB the issue
measured without a limit.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from pathlib import Path

import pytest

from encircle.comms import CommandKind, CommandMessage, FormationSpec, Mode, StateMessage, encode, state_topic
from encircle.comms.broker import (
    INSTALL_HINT,
    BrokerLimits,
    MosquittoBroker,
    MosquittoNotFound,
    find_mosquitto,
    generate_swarm_config,
    largest_message,
    largest_packet,
)
from encircle.comms.messages import MAX_PAYLOAD
from encircle.comms.mqtt_client import MqttClient, PacketTooLarge


def _have_mosquitto() -> bool:
    try:
        find_mosquitto()
        return True
    except MosquittoNotFound:
        return False


pytestmark = [pytest.mark.broker, pytest.mark.skipif(not _have_mosquitto(), reason=INSTALL_HINT)]

SWARM = "lim"
MB = 1 << 20


def _vm(pid: int, key: str) -> int:
    """VmHWM / VmRSS of a process, bytes."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
    raise KeyError(key)


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n % 128, n // 128
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def raw_publish(host: str, port: int, topic: str, size: int, chunk: int = 1 << 20) -> tuple[int, bool]:
    """An anonymous MQTT 3.1.1 client (a raw socket: the attacker's tool, not ours) that connects and
    streams one PUBLISH of ``size`` payload bytes. Returns (bytes sent, whether the broker cut it off)."""
    s = socket.create_connection((host, port), timeout=5)
    try:
        cid = b"attacker-%d" % time.monotonic_ns()
        var = b"\x00\x04MQTT\x04\x02\x00\x3c" + struct.pack("!H", len(cid)) + cid
        s.sendall(b"\x10" + _varint(len(var)) + var)
        if s.recv(4)[:1] != b"\x20":
            raise AssertionError("no CONNACK")
        t = topic.encode()
        s.sendall(b"\x30" + _varint(2 + len(t) + size) + struct.pack("!H", len(t)) + t)
        sent, block = 0, b"\0" * chunk
        try:
            while sent < size:
                n = min(chunk, size - sent)
                s.sendall(block[:n])
                sent += n
        except OSError:  # reset / broken pipe: the broker closed the connection
            return sent, True
        s.settimeout(2.0)
        try:
            return sent, s.recv(1) == b""
        except OSError:
            return sent, True
    finally:
        s.close()


def largest_command() -> bytes:
    """A FORMATION command whose payload is as long as the format allows (within 4 bytes)."""
    for n in range(400, 0, -1):
        try:
            return encode(
                CommandMessage(1, 0, time.time(), CommandKind.FORMATION, formation=FormationSpec("c", {"r": (1.0,) * n}))
            )
        except ValueError:
            continue
    raise AssertionError("no formation fits")


class Stream:
    """A 20 Hz state stream between two of our clients; records the arrival gaps."""

    def __init__(self, host: str, port: int):
        self.topic = state_topic(SWARM, 1)
        self.arrivals: list[float] = []
        self.rx = MqttClient("rx", host, port, on_message=lambda t, p: self.arrivals.append(time.monotonic()))
        self.rx.subscribe(self.topic)
        self.tx = MqttClient("tx", host, port)
        self.rx.start()
        self.tx.start()
        assert self.rx.wait_connected(5) and self.tx.wait_connected(5)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        k = 0
        while not self._stop.is_set():
            msg = StateMessage(1, k, time.time(), 39.0, 117.0, 10.0, 1.0, 0.0, 0.0, Mode.TRACKING)
            self.tx.publish(self.topic, encode(msg))
            k += 1
            self._stop.wait(0.05)

    def __enter__(self) -> Stream:
        self._thread.start()
        deadline = time.monotonic() + 5
        while not self.arrivals and time.monotonic() < deadline:
            time.sleep(0.01)
        assert self.arrivals, "the stream never arrived"
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(2)
        self.rx.stop()
        self.tx.stop()

    def max_gap(self, since: float) -> float:
        a = [t for t in self.arrivals if t >= since]
        return max((b - x for x, b in zip(a, a[1:])), default=float("inf"))


def test_limits_sized_from_the_wire_format(tmp_path):
    lim = BrokerLimits()
    assert largest_message() == 32 + MAX_PAYLOAD  # a FORMATION command with the largest payload
    assert largest_packet() < lim.max_packet_size <= 4 * largest_packet()
    setup = generate_swarm_config(tmp_path, SWARM, {1: "hunter", 2: "hunter"}, secure=False)
    conf = setup.conf_path.read_text()
    for line in lim.conf_lines() + ["max_connections 76"]:
        assert line in conf.splitlines(), line
    with pytest.raises(ValueError, match="max_packet_size"):
        BrokerLimits(max_packet_size=largest_packet() - 1)


@pytest.mark.timeout(60)
def test_100_mb_publish_refused_without_stalling_delivery(tmp_path):
    setup = generate_swarm_config(tmp_path, SWARM, {1: "hunter"}, secure=False)
    with MosquittoBroker(setup) as broker:
        pid = broker.pid
        assert pid is not None
        hwm0 = _vm(pid, "VmHWM")
        with Stream(broker.host, broker.port) as stream:
            t_attack = time.monotonic()
            sent, cut = raw_publish(broker.host, broker.port, state_topic(SWARM, 1), 100 * MB)
            t_cut = time.monotonic() - t_attack
            time.sleep(0.5)
            gap = stream.max_gap(t_attack)
            hwm = _vm(pid, "VmHWM")
        # the largest legitimate message still passes (client and broker limits agree)
        got: list[bytes] = []
        rx = MqttClient("rx2", broker.host, broker.port, on_message=lambda t, p: got.append(p))
        rx.subscribe("encircle/lim/cmd/#", qos=1)
        rx.start()
        tx = MqttClient("tx2", broker.host, broker.port)
        tx.start()
        assert rx.wait_connected(5) and tx.wait_connected(5)
        data = largest_command()
        for _ in range(50):
            tx.publish("encircle/lim/cmd/all", data, qos=1)
            time.sleep(0.05)
            if got:
                break
        rx.stop()
        tx.stop()
    # control: the same publish to mosquitto with its defaults (no max_packet_size) is read in whole
    with MosquittoBroker() as open_broker:
        pid = open_broker.pid
        assert pid is not None
        open0 = _vm(pid, "VmHWM")
        sent_open, cut_open = raw_publish(open_broker.host, open_broker.port, "x/1", 100 * MB)
        time.sleep(0.3)
        open_growth = _vm(pid, "VmHWM") - open0
    assert sent_open == 100 * MB and open_growth > 50 * MB, (sent_open, cut_open, open_growth / MB)
    assert cut and sent < 100 * MB, (sent, cut)
    assert gap < 0.4, f"delivery stalled {gap:.3f} s"  # the issue measured a 6 s stall; a neighbour goes stale at 0.25 s
    assert hwm - hwm0 < 16 * MB, f"broker peak memory grew {(hwm - hwm0) / MB:.1f} MB"
    assert got and got[0] == data and len(data) >= largest_message() - 4
    print(
        f"\n100 MB publish: cut off after {sent / MB:.1f} MB in {t_cut:.3f} s; broker peak memory "
        f"{hwm0 / MB:.1f} -> {hwm / MB:.1f} MB (without the limit: +{open_growth / MB:.0f} MB); largest gap in the "
        f"20 Hz stream {gap * 1000:.0f} ms"
    )


@pytest.mark.timeout(60)
def test_many_1_mb_publishes_refused_without_stalling_delivery(tmp_path):
    setup = generate_swarm_config(tmp_path, SWARM, {1: "hunter"}, secure=False)
    with MosquittoBroker(setup) as broker:
        pid = broker.pid
        assert pid is not None
        hwm0 = _vm(pid, "VmHWM")
        with Stream(broker.host, broker.port) as stream:
            t_attack = time.monotonic()
            results = []
            while time.monotonic() - t_attack < 2.0:  # 1 MB publishes, one after the other, for 2 s
                results.append(raw_publish(broker.host, broker.port, state_topic(SWARM, 1), MB, chunk=64 << 10))
            dur = time.monotonic() - t_attack
            time.sleep(0.3)
            gap = stream.max_gap(t_attack)
            hwm = _vm(pid, "VmHWM")
            n_rx = len([t for t in stream.arrivals if t >= t_attack])
    assert len(results) >= 20 and all(cut for _, cut in results)
    assert n_rx >= 30  # 2.3 s of a 20 Hz stream
    assert gap < 0.4, f"delivery stalled {gap:.3f} s"  # the issue measured a 6 s stall; a neighbour goes stale at 0.25 s
    assert hwm - hwm0 < 16 * MB
    print(
        f"\n{len(results)} x 1 MB publishes in {dur:.2f} s: all cut off (mean {sum(s for s, _ in results) / len(results) / 1024:.0f} KiB "
        f"sent each); broker peak memory {hwm0 / MB:.1f} -> {hwm / MB:.1f} MB; {n_rx} states delivered, largest gap "
        f"{gap * 1000:.0f} ms"
    )


@pytest.mark.timeout(30)
def test_client_maximum_packet_size_on_a_broker_without_limits():
    """Our client announces its Maximum Packet Size in CONNECT: even a broker with no size limit of its
    own (mosquitto's defaults) does not forward a bigger message to it; a client announcing a large
    maximum does get it (so the broker would have delivered it)."""
    with MosquittoBroker() as broker:
        small_rx: list[bytes] = []
        big_rx: list[bytes] = []
        a = MqttClient("limited", broker.host, broker.port, on_message=lambda t, p: small_rx.append(p))
        b = MqttClient("unlimited", broker.host, broker.port, max_packet_size=8 * MB, on_message=lambda t, p: big_rx.append(p))
        tx = MqttClient("tx", broker.host, broker.port, max_packet_size=8 * MB)
        for c in (a, b):
            c.subscribe("x/#")
        for c in (a, b, tx):
            c.start()
            assert c.wait_connected(5)
        big, small = b"B" * (512 << 10), b"small"
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not (small_rx and big_rx and b"small" in big_rx):
            tx.publish("x/big", big)
            tx.publish("x/small", small)
            time.sleep(0.1)
        for c in (a, b, tx):
            c.stop()
    assert big in big_rx and small in big_rx
    assert small in small_rx and big not in small_rx
    assert a.connects == 1 and a.lost == 0  # not disconnected: the broker just did not send it


def test_publish_above_the_limit_refused_by_our_client():
    c = MqttClient("x", "127.0.0.1", 1)
    with pytest.raises(PacketTooLarge, match="maximum packet size"):
        c.publish(state_topic(SWARM, 1), b"\0" * c.max_packet_size)


@pytest.mark.timeout(60)
def test_thousands_of_subscriptions_split_into_packets_the_broker_accepts(tmp_path):
    """An agent of a large swarm subscribes to every neighbour's state topic; one SUBSCRIBE with 2000
    filters (~50 KB) would exceed max_packet_size and be refused with a disconnect, again on every
    reconnect: the client splits them."""
    setup = generate_swarm_config(tmp_path, SWARM, {1: "hunter"}, secure=False)
    with MosquittoBroker(setup) as broker:
        got: list[str] = []
        c = MqttClient("many", broker.host, broker.port, on_message=lambda t, p: got.append(t))
        topics = [state_topic(SWARM, j) for j in range(2000)]
        for t in topics:
            c.subscribe(t)
        c.start()
        assert c.wait_connected(5)
        tx = MqttClient("tx", broker.host, broker.port)
        tx.start()
        assert tx.wait_connected(5)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and topics[-1] not in got:
            tx.publish(topics[-1], b"x")
            time.sleep(0.05)
        time.sleep(0.3)
        tx.stop()
        c.stop()
    assert topics[-1] in got
    assert c.connects == 1 and c.lost == 0 and not c.subscribe_failures


@pytest.mark.timeout(180)
def test_swarm_mission_unchanged_under_oversize_and_poisoning_attacks(tmp_path):
    """``paper-encircle-5v1`` (10 s, point mass, noise off) over the real broker while an anonymous
    client publishes 100 MB on ``state/1`` at t = 2 s, an insider re-publishes agent 1's newest state with
    sequence 0xFFFFFFF5 at t = 2.5 s, and 1 MB publishes follow at 20 per second for 2 s from t = 3 s.
    The metrics must stay within the tolerances the clean free-running run meets against the simulation
    (tests/integration/test_swarm_mqtt.py: encirclement 0.5 s, max error 5 cm; min distance 20 cm, see
    below); the
    poisoned state is rejected (``seq_jump``) by every receiver, and agent 1 never leaves a neighbour
    table in the 1.2 s after the poisoned state (before the fix: every table, for ~1 s)."""
    import json

    from encircle.comms import decode
    from encircle.config.scenario import load_scenario
    from encircle.experiments.metrics import compute_metrics
    from encircle.sim.runner import simulate
    from encircle.swarm.launcher import SwarmRun, run_swarm

    scn = load_scenario(
        "paper-encircle-5v1",
        {
            "duration_s": 10.0,
            "vehicle.model": "point_mass",
            "noise.position_sigma_m": [0.0, 0.0],
            "noise.velocity_sigma_mps": 0.0,
        },
    )
    ms = compute_metrics(simulate(scn))
    report: dict = {}

    def attacker(setup, t0):
        topic = state_topic("encircle", 1)
        newest: list[bytes] = []
        spy = MqttClient("spy", setup.host, setup.port, on_message=lambda t, p: newest.append(p))
        spy.subscribe(topic)
        spy.start()
        time.sleep(max(0.0, t0 + 2.0 - time.time()))
        report["big"] = raw_publish(setup.host, setup.port, topic, 100 * MB)
        time.sleep(max(0.0, t0 + 2.5 - time.time()))
        m = decode(newest[-1])
        assert isinstance(m, StateMessage)
        poisoned = StateMessage(1, 0xFFFFFFF5, time.time(), m.lat_deg, m.lon_deg, m.alt_m, m.v_n, m.v_e, m.v_d, m.mode)
        spy.publish(topic, encode(poisoned))
        report["poisoned_at"] = time.time() - t0
        time.sleep(max(0.0, t0 + 3.0 - time.time()))
        cuts = []
        while time.time() < t0 + 5.0:
            cuts.append(raw_publish(setup.host, setup.port, topic, MB, chunk=64 << 10)[1])
            time.sleep(0.05)
        report["mb_cut"] = cuts
        spy.stop()

    out = tmp_path / "attacked"
    m = run_swarm(SwarmRun(scn, out, plots=False, on_start=attacker))
    assert report["big"][1] and report["mb_cut"] and all(report["mb_cut"]), report
    d_enc = abs(m["encirclement_time_s"] - ms["encirclement_time_s"])
    d_err = abs(m["max_tracking_error_m"] - ms["max_tracking_error_m"])
    d_min = abs(m["min_distance_m"] - ms["min_distance_m"])
    assert m["collisions"] == 0 and m["min_distance_m"] > scn.avoidance.Rs_m
    # the failure: encirclement 5.2 s -> 16.6 s, every agent holding, then landing. The minimum
    # distance gets 0.2 m here (the clean test's 0.1 m holds on an idle machine): with Eq. 5's step at Rc
    # one state made late by a loaded machine moves it by ~0.1 m (measured 0.14 m at load 45, the attack
    # cut off in ms); benchmarks/bench_broker_attack.py compares clean and attacked runs of the same seeds
    assert d_enc <= 0.5 and d_err <= 0.05 and d_min <= 0.2, (d_enc, d_err, d_min)
    logs = {i: json.loads((out / "swarm" / "logs" / f"agent-{i}.json").read_text()) for i in range(5)}
    # checks on the attack window (t = 2 s to 6 s); a loaded machine can make a process late at the start
    attack = (2.0, 6.0)
    for i, s in logs.items():
        holds = [e for e in s["events"] if e.get("reason") == "comms_silent" and attack[0] <= (e["t"] or 0) <= attack[1]]
        assert not holds, (i, holds)
        if i == 1:
            continue
        assert s["rejected"].get("seq_jump", 0) == 1, (i, s["rejected"])
        t0 = json.loads((out / "swarm" / "timeline.json").read_text())["t0"]
        left = [(round(e[0] - t0, 3), e[3]) for e in s["neighbour_events"] if e[1] == 1 and e[2] == "left"]
        # before the fix agent 1 left every table for ~1 s right after the poisoned state; a load spike on
        # the shared machine can make a state late elsewhere, so the check is on the 1.2 s that follow it
        tp = report["poisoned_at"]
        assert not [x for x in left if tp - 0.1 <= x[0] <= tp + 1.2], (i, left, report, s["overruns"])
    gs = json.loads((out / "swarm" / "ground.json").read_text())
    assert gs["agents"][1]["rejected"].get("seq_jump", 0) == 1
    assert not [e for e in gs["events"] if e["event"] == "lost" and attack[0] <= e["t"] <= attack[1]]
    assert [a["kind"] for a in gs["alarms"] if a.get("id") == 1] == ["sequence_jump"]
    print(
        f"\nattacked swarm vs simulation: encirclement {m['encirclement_time_s']} vs {ms['encirclement_time_s']} s, max err "
        f"{m['max_tracking_error_m']:.4f} vs {ms['max_tracking_error_m']:.4f} m, min dist {m['min_distance_m']:.4f} vs "
        f"{ms['min_distance_m']:.4f} m; 100 MB + {len(report['mb_cut'])} x 1 MB cut off; poisoned seq at "
        f"{report['poisoned_at']:.2f} s rejected by 4 agents + ground station, agent 1 never left a neighbour table"
    )
